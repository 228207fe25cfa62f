"""Same-host shared memory for Step tensors (`MapSharedMemory`, protocol_minor 2).

When the client runs on the server's host, a session's dense Step tensors can live in a file
both processes map: the client writes the actions into it, the Step messages carry no tensors,
and the outputs are read back from it. With a `Doorbell` the Step messages themselves leave
gRPC: a byte on a Unix socket steps the session, and the reply (episode ends, step index, or an
error) comes back on it. `VectorClient` does this by itself where it can (its
`shared_memory` argument) and keeps in-message tensors where it cannot: a server on another host
(the file does not open here, or holds another token), another user's server (only its user
opens its files), or a server without the "shared_memory" capability.
"""

from __future__ import annotations

import mmap
import os
import socket

import numpy as np

from ._proto import tensor_pb2, uav_env_pb2
from .errors import DeadlineExceeded, ServerUnavailable, UavEnvError, from_status

_DTYPES = {tensor_pb2.DTYPE_FLOAT32: np.dtype("<f4"), tensor_pb2.DTYPE_UINT8: np.dtype("u1")}
_FIELDS = (
    "actions",
    "observations",
    "rewards",
    "terminated",
    "truncated",
    "active",
    "arena_done",
    "episode_start",
)


class SharedMemory:
    """One session's mapped file, with a numpy view per region (`actions`, `observations`, ...).

    Use `open`, which returns None where the file is not this host's."""

    def __init__(self, mapped: mmap.mmap, views: dict[str, np.ndarray]) -> None:
        self._mmap = mapped
        self.views = views

    @classmethod
    def open(cls, response: uav_env_pb2.MapSharedMemoryResponse) -> SharedMemory | None:
        """Maps the file `response` describes, or None where it is not this host's."""
        try:
            fd = os.open(response.path, os.O_RDWR)
        except OSError:
            return None
        try:
            if os.fstat(fd).st_size != response.size_bytes or len(response.token) != 16:
                return None
            mapped = mmap.mmap(fd, response.size_bytes)
        except (OSError, ValueError):
            return None
        finally:
            os.close(fd)
        if mapped[:16] != response.token:
            mapped.close()
            return None
        regions = {}
        for name in _FIELDS:
            region = getattr(response, name)
            dtype = _DTYPES.get(region.dtype)
            count = int(np.prod(region.shape))
            if (
                dtype is None
                or not response.HasField(name)
                or region.offset + count * dtype.itemsize > response.size_bytes
            ):
                mapped.close()
                raise ValueError(f"MapSharedMemory: region {name} does not fit the file")
            regions[name] = (dtype, count, region.offset, tuple(region.shape))
        views = {
            name: np.frombuffer(mapped, dtype=dtype, count=count, offset=offset).reshape(shape)
            for name, (dtype, count, offset, shape) in regions.items()
        }
        return cls(mapped, views)

    def write_actions(self, actions: np.ndarray) -> None:
        """Copies [A, U, D] float32 actions into the actions region."""
        np.copyto(self.views["actions"], actions, casting="no")

    def read(self, name: str) -> np.ndarray:
        """A read-only copy of output region `name` (bool for the flags), as a decoded
        in-message tensor would be: the region itself is overwritten by the next step."""
        out = self.views[name].copy()
        if out.dtype == np.uint8:
            out = out.view(np.bool_)
        out.setflags(write=False)
        return out

    def close(self) -> None:
        """Unmaps the file (views handed out before are copies and stay valid)."""
        self.views = {}
        try:
            self._mmap.close()
        except BufferError:
            # A caller still holds a view of the mapping; it is unmapped when that goes.
            pass


class Doorbell:
    """A session's doorbell socket (`MapSharedMemoryResponse.doorbell_path`): `send` rings it
    (one Step through shared memory), `receive` returns that Step's StepResponse or raises its
    error. After a timeout or a broken socket it is `broken` and must not be used again."""

    def __init__(self, path: str, timeout: float) -> None:
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._socket.settimeout(timeout)
        self.timeout = timeout
        self.broken = False
        #: Where replies are received, grown to the largest so far (one reply is usually one
        #: `recv_into`, with no allocation).
        self._buffer = bytearray(1 << 16)
        try:
            # "@name" is in Linux's abstract namespace: its address is a NUL byte and the name.
            self._socket.connect("\0" + path[1:] if path.startswith("@") else path)
        except OSError:
            self._socket.close()
            raise

    def send(self) -> None:
        try:
            self._socket.sendall(b"\x01")
        except OSError as e:
            raise self._fail(ServerUnavailable(message=f"doorbell: {e}")) from None

    def receive(self) -> uav_env_pb2.StepResponse:
        try:
            reply = uav_env_pb2.DoorbellReply.FromString(self._read_frame())
        except TimeoutError:
            raise self._fail(
                DeadlineExceeded(message=f"doorbell: no reply within {self.timeout} s")
            ) from None
        except OSError as e:
            raise self._fail(ServerUnavailable(message=f"doorbell: {e}")) from None
        if reply.HasField("error"):
            raise from_status(reply.error.code, reply.error.message)
        return reply.response

    def _read_frame(self) -> bytes:
        """One reply's body: after a little-endian u32 length, that many bytes. The server
        sends one reply per ring, so nothing may follow it."""
        got = self._recv_into(0)
        while got < 4:
            got += self._recv_into(got)
        end = 4 + int.from_bytes(self._buffer[:4], "little")
        if end > len(self._buffer):
            self._buffer.extend(bytes(end - len(self._buffer)))
        while got < end:
            got += self._recv_into(got)
        if got != end:
            raise ConnectionResetError(f"doorbell: {got - end} bytes after a reply")
        return bytes(memoryview(self._buffer)[4:end])

    def _recv_into(self, at: int) -> int:
        n = self._socket.recv_into(memoryview(self._buffer)[at:])
        if not n:
            raise ConnectionResetError("the server closed the doorbell")
        return n

    def _fail(self, error: UavEnvError) -> UavEnvError:
        self.close()
        return error

    def close(self) -> None:
        self.broken = True
        self._socket.close()
