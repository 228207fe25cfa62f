"""`ClientOptions`: every `VectorClient` option an adapter passes through, as one object.

Each adapter (Gymnasium, PettingZoo, SB3, TorchRL) takes ``options=ClientOptions(...)`` and,
as keyword arguments, any of its fields (``preset=``, ``seed=``, ``num_arenas=``, ``token=``,
...; these win over ``options``), and hands the whole object to `VectorClient`, so any client
option (shared memory, doorbell, credentials, failover, ...) reaches the servers through any
adapter. Only what is the adapter's own (render mode, TorchRL device, ...) is in its signature.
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
    def merge(
        cls, options: ClientOptions | None, address: Address | Sequence[Address], **given: Any
    ) -> ClientOptions:
        """`options` (None: the defaults) with an adapter's `address` (when not None) and the
        client options its caller named (`given`), which win over `options`'. An unknown name
        raises TypeError listing the known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(given) - known)
        if unknown:
            raise TypeError(
                f"unknown client option(s) {', '.join(unknown)}; "
                f"the options are ClientOptions' fields: {', '.join(sorted(known))}"
            )
        if address is not None:
            given["address"] = address
        return replace(options if options is not None else cls(), **given)

    def one_arena(self, adapter: str) -> ClientOptions:
        """These options, checked to ask for the one arena a single-arena `adapter` runs."""
        if self.num_arenas != 1:
            raise ValueError(f"{adapter} runs one arena, options ask for {self.num_arenas}")
        return self

    def client(self, **fixed: Any) -> VectorClient:
        """A `VectorClient` of these options and the adapter's `fixed` ones (autoreset,
        done_mode, ...)."""
        kwargs = {f.name: getattr(self, f.name) for f in fields(self)}
        address = kwargs.pop("address")
        return VectorClient(address, **{**kwargs, **fixed})
