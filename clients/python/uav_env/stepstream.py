"""`StepStream`: one bidirectional StepStream call with a deadline per request."""

from __future__ import annotations

import collections
import queue
import threading
import time
from typing import Any

import grpc

from ._proto import uav_env_pb2, uav_env_pb2_grpc
from .errors import DeadlineExceeded, ServerUnavailable, from_rpc_error


class StepStream:
    """One StepStream call: requests go in through a queue, responses come back in order.

    gRPC streams have one deadline for their whole life, which would cut off a long training
    run, so each request instead gets `timeout` seconds for its response: a watchdog thread
    cancels the stream when the oldest unanswered request is older than that, and `receive`
    then raises DeadlineExceeded. After any error the stream is finished (`broken`).
    """

    _END = object()

    def __init__(self, stub: uav_env_pb2_grpc.UavEnvStub, *, timeout: float) -> None:
        self.timeout = timeout
        self._requests: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._call = stub.StepStream(iter(self._requests.get, self._END))
        self._sent_at: collections.deque[float] = collections.deque()
        self._closed = threading.Event()
        self._timed_out = False
        self.broken = False
        self._watchdog = threading.Thread(
            target=self._watch, name="uav-env-stepstream-watchdog", daemon=True
        )
        self._watchdog.start()

    def _watch(self) -> None:
        period = min(max(self.timeout / 4, 0.01), 0.5)
        while not self._closed.wait(period):
            sent = self._sent_at
            if sent and time.monotonic() - sent[0] > self.timeout:
                self._timed_out = True
                self._call.cancel()
                return

    def send(self, request: uav_env_pb2.StepRequest) -> None:
        """Queues one StepRequest."""
        if self.broken:
            raise ServerUnavailable(message="StepStream is closed")
        self._sent_at.append(time.monotonic())
        self._requests.put(request)

    def receive(self) -> uav_env_pb2.StepResponse:
        """Waits for the response to the oldest unanswered request."""
        try:
            response = next(self._call)
        except StopIteration:
            self._fail()
            raise ServerUnavailable(message="StepStream ended by the server") from None
        except grpc.RpcError as e:
            self._fail()
            if self._timed_out:
                raise DeadlineExceeded(
                    message=f"no StepStream response within {self.timeout} s"
                ) from None
            raise from_rpc_error(e) from None
        self._sent_at.popleft()
        return response

    def _fail(self) -> None:
        self.broken = True
        self._closed.set()
        self._sent_at.clear()

    def close(self) -> None:
        """Half-closes the stream and lets the server finish it."""
        if not self._closed.is_set():
            self._closed.set()
            self._requests.put(self._END)
        if not self.broken:
            self.broken = True
            self._call.cancel()


__all__ = ["StepStream"]
