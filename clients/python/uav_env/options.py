"""`ClientOptions`: every `VectorClient` option an adapter passes through, as one object.

Each adapter (Gymnasium, PettingZoo, SB3, TorchRL) takes ``options=ClientOptions(...)`` next to
its own keyword arguments and hands the whole object to `VectorClient`, so any client option
(shared memory, doorbell, credentials, failover, ...) reaches the servers through any adapter.
What an adapter's contract fixes (autoreset and done modes, one arena for single-arena
adapters) it sets itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from .config import Config
from .connection import DEFAULT_TIMEOUT, Credentials, Pem
from .vector import Address, VectorClient


@dataclass(frozen=True)
class ClientOptions:
    """`VectorClient`'s options but the modes an adapter fixes (see `VectorClient` for each)."""

    address: Address | Sequence[Address] = None
    preset: str | None = "paper-crossing"
    config: Config = None
    num_arenas: int = 1
    seed: int = 0
    stream: bool = False
    shared_memory: bool = True
    doorbell: bool = True
    timeout: float = DEFAULT_TIMEOUT
    failover: bool = False
    tls_ca: Pem | None = None
    token: str | None = None
    credentials: Credentials | None = None

    @classmethod
    def merge(cls, options: ClientOptions | None, **arguments: Any) -> ClientOptions:
        """`options` (None: the defaults) with each of an adapter's keyword `arguments` that
        differs from the field's default: an argument left at its default keeps `options`."""
        base = options if options is not None else cls()
        defaults = cls()
        changed = {
            name: value
            for name, value in arguments.items()
            if value is not getattr(defaults, name) and value != getattr(defaults, name)
        }
        return replace(base, **changed)

    def client(self, **fixed: Any) -> VectorClient:
        """A `VectorClient` of these options and the adapter's `fixed` ones (autoreset,
        done_mode, ...)."""
        kwargs = {f.name: getattr(self, f.name) for f in fields(self)}
        address = kwargs.pop("address")
        return VectorClient(address, **{**kwargs, **fixed})
