"""`Outcome`: what one server's call gave, its value or the `UavEnvError` it failed with.

A batch call goes to every server at once and must hear from all of them before it decides
what a failure means (failover or raise), so each server's result is kept as an `Outcome`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from .errors import UavEnvError

T = TypeVar("T")


@dataclass(frozen=True)
class Outcome(Generic[T]):
    """A call's `value`, or the `error` it raised (exactly one is set)."""

    value: T | None = None
    error: UavEnvError | None = None

    @classmethod
    def of(cls, call: Callable[..., T], *args: Any, **kwargs: Any) -> Outcome[T]:
        """Runs `call(*args, **kwargs)`, keeping a `UavEnvError` it raises (other errors
        propagate)."""
        try:
            return cls(value=call(*args, **kwargs))
        except UavEnvError as e:
            return cls(error=e)

    @property
    def ok(self) -> bool:
        """True when the call returned."""
        return self.error is None

    def get(self) -> T:
        """The value; raises the error."""
        if self.error is not None:
            raise self.error
        return self.value  # type: ignore[return-value]
