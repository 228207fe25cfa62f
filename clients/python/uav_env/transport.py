"""`Transport`: how one server's session is stepped, chosen once per server.

- `UnaryTransport`: one Step call per step, on the client's small thread pool.
- `StreamTransport`: the session's steps on one StepStream (reopened after it breaks).
- `DoorbellTransport`: a byte on the session's doorbell socket steps it, with no gRPC call
  (shared memory only); once the doorbell breaks, its unary or stream transport takes over.

The unary and stream transports may carry the session's `SharedMemory` (a file client and
server both map): the actions are then written into the file, the StepRequest carries no
tensor, and `outputs` reads the step's tensors from the file when the response says they are
there. `open_transport` picks the transport of a new session from its server's capabilities.

Exactly-once retries: every Step names the step index it advances from
(`StepRequest.expected_step_index`, the index of the session's latest Reset or Step response).
A Step whose response is lost (`DeadlineExceeded`, `ServerUnavailable`, a broken stream or
doorbell) may or may not have been applied; it is sent again as it was, up to the connection's
`max_retries` times, and the server applies it once: it steps if the first attempt never
arrived, or answers the applied Step again, the same bytes, without stepping. Only servers that
list the "exactly_once_steps" capability are sent a Step again (an older one ignores the index
and would apply it twice).
"""

from __future__ import annotations

import ipaddress
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from concurrent.futures import Future
from typing import ClassVar

import grpc
import numpy as np

from ._proto import tensor_pb2, uav_env_pb2
from .connection import Connection, StepStream
from .errors import DeadlineExceeded, ServerUnavailable, UavEnvError
from .results import OUTPUTS, decode_outputs
from .shm import Doorbell, SharedMemory

log = logging.getLogger(__name__)

#: Runs a call on the client's thread pool: submit(fn, *args) -> Future.
Submit = Callable[..., Future]


def lost(error: UavEnvError) -> bool:
    """Whether a Step that failed with `error` may or may not have been applied (its response
    was lost), so that it is sent again: a passed deadline (DEADLINE_EXCEEDED, or CANCELLED,
    which servers answer when they time a call out themselves) or an unreachable server."""
    return isinstance(error, (DeadlineExceeded, ServerUnavailable)) or (
        error.code == grpc.StatusCode.CANCELLED
    )


class Transport(ABC):
    """Steps one session on one server: `send` a step's actions, then `receive` its response.

    Errors are `UavEnvError`s, raised by `send` (the step never left) or by `receive`.
    """

    #: The path's name, as `VectorClient.transports` lists it.
    name: ClassVar[str]

    def __init__(
        self,
        connection: Connection,
        session_id: str,
        shm: SharedMemory | None = None,
        capabilities: Callable[[], frozenset[str]] | None = None,
    ) -> None:
        self.connection = connection
        self.session_id = session_id
        #: The session's mapped shared-memory file, when the server shares this host.
        self.shm = shm
        #: The step index of the session's latest response, which the next Step advances
        #: from (a transport is opened on a new session: 0).
        self.step_index = 0
        self._capabilities = capabilities or (
            lambda: frozenset(connection.server_info().capabilities)
        )
        self._applies_once: bool | None = None

    def applies_steps_once(self) -> bool:
        """Whether the server applies a Step sent again once ("exactly_once_steps"), asked
        once; False while it cannot be asked (a Step is then never sent twice)."""
        if self._applies_once is None:
            try:
                self._applies_once = "exactly_once_steps" in self._capabilities()
            except UavEnvError:
                return False
        return self._applies_once

    def reset(self, request: uav_env_pb2.ResetRequest) -> uav_env_pb2.ResetResponse:
        """Resets the session's arenas (a unary call on every path)."""
        response = self.connection.call("Reset", request)
        self.step_index = response.step_index
        return response

    def _answered(self, response: uav_env_pb2.StepResponse) -> uav_env_pb2.StepResponse:
        """Records the step index of a Step's response and returns it."""
        self.step_index = response.step_index
        return response

    def _retry(
        self,
        request: uav_env_pb2.StepRequest,
        error: UavEnvError,
        call: Callable[[uav_env_pb2.StepRequest], uav_env_pb2.StepResponse],
    ) -> uav_env_pb2.StepResponse:
        """Sends `request`, whose response was lost with `error`, again with `call` until one
        arrives, up to the connection's `max_retries` times; raises the last error (at once
        where the server would not apply it once)."""
        if not self.applies_steps_once():
            raise error
        for attempt in range(1, self.connection.max_retries + 1):
            log.info(
                "uav-env: Step from index %d on %s lost (%s): sending it again (retry %d)",
                request.expected_step_index,
                self.connection.address,
                error,
                attempt,
            )
            try:
                return call(request)
            except UavEnvError as e:
                if not lost(e):
                    raise
                error = e
        raise error

    @abstractmethod
    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        """Sends one step's actions [n, U, D] (little-endian float32, C order) for the
        session's arenas. defer: `receive` follows at once on this thread, so the transport
        may do its work there instead."""

    @abstractmethod
    def receive(self) -> uav_env_pb2.StepResponse:
        """Waits for the response to the step `send` sent."""

    def outputs(self, response: uav_env_pb2.StepResponse) -> dict[str, np.ndarray]:
        """A response's dense outputs by field name: from the shared memory when the response
        says they are there, else decoded from the message."""
        if not response.shared_memory:
            return decode_outputs(response)
        if self.shm is None:
            raise UavEnvError(
                grpc.StatusCode.INTERNAL, "a Step was answered in shared memory never mapped"
            )
        return {name: self.shm.read(name) for name in OUTPUTS}

    def close(self) -> None:
        """Closes what the transport opened (not the session)."""
        if self.shm is not None:
            self.shm.close()

    def _request(self, actions: np.ndarray) -> uav_env_pb2.StepRequest:
        """The StepRequest of `actions` from the session's step index: written into the shared
        memory when there is one."""
        if self.shm is not None:
            self.shm.write_actions(actions)
            return uav_env_pb2.StepRequest(
                session_id=self.session_id,
                shared_memory=True,
                expected_step_index=self.step_index,
            )
        tensor = tensor_pb2.Tensor(
            dtype=tensor_pb2.DTYPE_FLOAT32, shape=actions.shape, data=actions.tobytes()
        )
        return uav_env_pb2.StepRequest(
            session_id=self.session_id, actions=tensor, expected_step_index=self.step_index
        )


class UnaryTransport(Transport):
    """One unary Step call per step, run on the client's pool (or, deferred, on the thread
    that receives it)."""

    name = "unary"

    def __init__(
        self,
        connection: Connection,
        session_id: str,
        shm: SharedMemory | None,
        submit: Submit,
        capabilities: Callable[[], frozenset[str]] | None = None,
    ) -> None:
        super().__init__(connection, session_id, shm, capabilities)
        self._submit = submit
        self._pending: Future | uav_env_pb2.StepRequest | None = None
        self._sent = uav_env_pb2.StepRequest()

    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        request = self._sent = self._request(actions)
        self._pending = request if defer else self._submit(self.connection.call, "Step", request)

    def receive(self) -> uav_env_pb2.StepResponse:
        pending, self._pending = self._pending, None
        if pending is None:
            raise UavEnvError(grpc.StatusCode.FAILED_PRECONDITION, "receive: nothing was sent")
        try:
            if isinstance(pending, Future):
                response = pending.result()
            else:
                response = self._step(pending)
        except UavEnvError as e:
            if not lost(e):
                raise
            response = self._retry(self._sent, e, self._step)
        return self._answered(response)

    def _step(self, request: uav_env_pb2.StepRequest) -> uav_env_pb2.StepResponse:
        return self.connection.call("Step", request)


class StreamTransport(Transport):
    """The session's steps on one StepStream, opened on the first step and after it broke."""

    name = "stream"

    def __init__(
        self,
        connection: Connection,
        session_id: str,
        shm: SharedMemory | None = None,
        capabilities: Callable[[], frozenset[str]] | None = None,
    ) -> None:
        super().__init__(connection, session_id, shm, capabilities)
        self._stream: StepStream | None = None
        self._sent = uav_env_pb2.StepRequest()

    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        request = self._sent = self._request(actions)
        if self._stream is None or self._stream.broken:
            self._stream = self.connection.step_stream()
        self._stream.send(request)

    def receive(self) -> uav_env_pb2.StepResponse:
        if self._stream is None:
            raise UavEnvError(grpc.StatusCode.FAILED_PRECONDITION, "receive: nothing was sent")
        try:
            response = self._stream.receive()
        except UavEnvError as e:
            if not lost(e):
                raise
            response = self._retry(self._sent, e, self._on_new_stream)
        return self._answered(response)

    def _on_new_stream(self, request: uav_env_pb2.StepRequest) -> uav_env_pb2.StepResponse:
        """`request` on a new stream (the one it was lost on is broken)."""
        if self._stream is not None:
            self._stream.close()
        self._stream = self.connection.step_stream()
        self._stream.send(request)
        return self._stream.receive()

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
        super().close()


class DoorbellTransport(Transport):
    """Steps by ringing the session's doorbell (the actions are in the shared memory of
    `fallback`, which steps the session over gRPC once the doorbell has broken)."""

    name = "doorbell"

    def __init__(self, fallback: Transport, doorbell: Doorbell) -> None:
        if fallback.shm is None:
            raise ValueError("a doorbell needs the session's shared memory")
        super().__init__(fallback.connection, fallback.session_id, fallback.shm)
        self.fallback = fallback
        self.doorbell = doorbell
        self._rung = False
        self._actions: np.ndarray | None = None

    def reset(self, request: uav_env_pb2.ResetRequest) -> uav_env_pb2.ResetResponse:
        # The fallback keeps the session's step index for both paths.
        return self.fallback.reset(request)

    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        self._rung = not self.doorbell.broken
        if not self._rung:
            self.fallback.send(actions, defer=defer)
            return
        assert self.shm is not None
        self.shm.write_actions(actions)
        self._actions = actions
        self.doorbell.send()

    def receive(self) -> uav_env_pb2.StepResponse:
        if not self._rung:
            return self.fallback.receive()
        try:
            response = self.doorbell.receive()
        except UavEnvError as e:
            if not (lost(e) and self.fallback.applies_steps_once()):
                raise
            # The ring may have stepped the session: the same Step over gRPC, through the same
            # file and from the same index, is applied once (and retried there if lost again).
            assert self._actions is not None
            self.fallback.send(self._actions, defer=True)
            return self.fallback.receive()
        return self.fallback._answered(response)

    def close(self) -> None:
        self.doorbell.close()
        self.fallback.close()  # which closes the shared memory


def open_transport(
    connection: Connection,
    session_id: str,
    *,
    capabilities: Callable[[], frozenset[str]],
    stream: bool,
    shared_memory: bool,
    doorbell: bool,
    submit: Submit,
) -> Transport:
    """The transport of a new session (see `uav_env.vector.VectorClient` for the options).

    With `shared_memory`, a server reached over loopback that offers it (`capabilities()`,
    asked only then) maps the session's file; a file that does not open here (the loopback
    address led elsewhere, e.g. a container's published port) or a failed mapping leave the
    session on in-message tensors. With `doorbell` too, and a doorbell offered, steps ring it.
    Otherwise steps are StepStream messages (`stream`) or unary calls.
    """
    shm, bell = None, None
    if shared_memory and is_loopback(connection.address) and "shared_memory" in capabilities():
        shm, bell = _map_shared_memory(connection, session_id, doorbell)
    grpc_path: Transport = (
        StreamTransport(connection, session_id, shm, capabilities)
        if stream
        else UnaryTransport(connection, session_id, shm, submit, capabilities)
    )
    return grpc_path if bell is None else DoorbellTransport(grpc_path, bell)


def _map_shared_memory(
    connection: Connection, session_id: str, doorbell: bool
) -> tuple[SharedMemory | None, Doorbell | None]:
    """Maps the session's shared memory and connects its doorbell (when asked for and offered);
    None for what could not be had."""
    request = uav_env_pb2.MapSharedMemoryRequest(session_id=session_id, doorbell=doorbell)
    try:
        response = connection.call("MapSharedMemory", request)
        shm = SharedMemory.open(response)
    except (UavEnvError, ValueError) as e:
        # The server could not make the file (e.g. a full /dev/shm), or described it oddly:
        # the session still works over in-message tensors.
        log.warning("uav-env: no shared memory with %s (%s)", connection.address, e)
        return None, None
    if shm is None or not response.doorbell_path:
        return shm, None
    try:
        return shm, Doorbell(response.doorbell_path, connection.timeout)
    except OSError as e:
        log.warning("uav-env: no doorbell with %s (%s)", connection.address, e)
        return shm, None


def is_loopback(address: str) -> bool:
    """Whether `address` ("host:port") names this machine through a loopback address."""
    host = address.rsplit(":", 1)[0].strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
