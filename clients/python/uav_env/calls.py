"""`CallPool`: calls to several servers at once, on a small thread pool.

A blocking gRPC call releases the GIL while it waits, so one thread per server keeps every
server's call in flight; on 2 cores this measured faster than gRPC's own futures (whose
completion goes through an extra polling thread): BENCHMARKS.md, "The Python client".
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

from .outcome import Outcome

T = TypeVar("T")


class CallPool:
    """Threads for up to `size()` concurrent calls (grown when `size()` grows, e.g. when a
    failover adds servers)."""

    def __init__(self, size: Callable[[], int]) -> None:
        self._size = size
        self._pool: ThreadPoolExecutor | None = None
        self._workers = 0

    def submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Runs `fn(*args)` on the pool."""
        workers = max(1, self._size())
        if self._pool is None or self._workers < workers:
            if self._pool is not None:
                self._pool.shutdown(wait=False)
            self._workers = workers
            self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="uav-env-rpc")
        return self._pool.submit(fn, *args)

    def run_all(self, calls: list[Callable[[], T]]) -> list[Outcome[T]]:
        """Makes the calls all at once (the last on this thread, the others on the pool) and
        waits for every one, even after a failure; their outcomes, in call order."""
        if not calls:
            return []
        *others, last = calls
        futures = [self.submit(Outcome.of, call) for call in others]
        mine = Outcome.of(last)
        return [*(f.result() for f in futures), mine]

    def close(self) -> None:
        """Waits for the calls in flight and stops the threads."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
