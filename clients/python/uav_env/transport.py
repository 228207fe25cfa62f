"""`Transport`: how one server's session is stepped, chosen once per server.

- `UnaryTransport`: one Step call per step, on the client's small thread pool.
- `StreamTransport`: the session's steps on one StepStream (reopened after it breaks).
- `DoorbellTransport`: a byte on the session's doorbell socket steps it, with no gRPC call
  (shared memory only); once the doorbell breaks, its unary or stream transport takes over.

The unary and stream transports may carry the session's `SharedMemory` (a file client and
server both map): the actions are then written into the file, the StepRequest carries no
tensor, and `outputs` reads the step's tensors from the file when the response says they are
there. `open_transport` picks the transport of a new session from its server's capabilities.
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
from .errors import UavEnvError
from .results import OUTPUTS, decode_outputs
from .shm import Doorbell, SharedMemory

log = logging.getLogger(__name__)

#: Runs a call on the client's thread pool: submit(fn, *args) -> Future.
Submit = Callable[..., Future]


class Transport(ABC):
    """Steps one session on one server: `send` a step's actions, then `receive` its response.

    Errors are `UavEnvError`s, raised by `send` (the step never left) or by `receive`.
    """

    #: The path's name, as `VectorClient.transports` lists it.
    name: ClassVar[str]

    def __init__(
        self, connection: Connection, session_id: str, shm: SharedMemory | None = None
    ) -> None:
        self.connection = connection
        self.session_id = session_id
        #: The session's mapped shared-memory file, when the server shares this host.
        self.shm = shm

    def reset(self, request: uav_env_pb2.ResetRequest) -> uav_env_pb2.ResetResponse:
        """Resets the session's arenas (a unary call on every path)."""
        return self.connection.call("Reset", request)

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
        """The StepRequest of `actions`: written into the shared memory when there is one."""
        if self.shm is not None:
            self.shm.write_actions(actions)
            return uav_env_pb2.StepRequest(session_id=self.session_id, shared_memory=True)
        tensor = tensor_pb2.Tensor(
            dtype=tensor_pb2.DTYPE_FLOAT32, shape=actions.shape, data=actions.tobytes()
        )
        return uav_env_pb2.StepRequest(session_id=self.session_id, actions=tensor)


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
    ) -> None:
        super().__init__(connection, session_id, shm)
        self._submit = submit
        self._pending: Future | uav_env_pb2.StepRequest | None = None

    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        request = self._request(actions)
        self._pending = request if defer else self._submit(self.connection.call, "Step", request)

    def receive(self) -> uav_env_pb2.StepResponse:
        pending, self._pending = self._pending, None
        if isinstance(pending, Future):
            return pending.result()
        if pending is None:
            raise UavEnvError(grpc.StatusCode.FAILED_PRECONDITION, "receive: nothing was sent")
        return self.connection.call("Step", pending)


class StreamTransport(Transport):
    """The session's steps on one StepStream, opened on the first step and after it broke."""

    name = "stream"

    def __init__(
        self, connection: Connection, session_id: str, shm: SharedMemory | None = None
    ) -> None:
        super().__init__(connection, session_id, shm)
        self._stream: StepStream | None = None

    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        request = self._request(actions)
        if self._stream is None or self._stream.broken:
            self._stream = self.connection.step_stream()
        self._stream.send(request)

    def receive(self) -> uav_env_pb2.StepResponse:
        if self._stream is None:
            raise UavEnvError(grpc.StatusCode.FAILED_PRECONDITION, "receive: nothing was sent")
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

    def send(self, actions: np.ndarray, *, defer: bool = False) -> None:
        self._rung = not self.doorbell.broken
        if not self._rung:
            self.fallback.send(actions, defer=defer)
            return
        assert self.shm is not None
        self.shm.write_actions(actions)
        self.doorbell.send()

    def receive(self) -> uav_env_pb2.StepResponse:
        return self.doorbell.receive() if self._rung else self.fallback.receive()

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
        StreamTransport(connection, session_id, shm)
        if stream
        else UnaryTransport(connection, session_id, shm, submit)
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
