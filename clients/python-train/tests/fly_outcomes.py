"""The Rust `fly` example against `uav-env-eval`'s episodes: where the example is, and how many
episodes the two flew alike."""

from __future__ import annotations

import os
from typing import Any

#: The `fly` example (feature onnx), as scripts/test.sh builds it; unset: the tests skip.
FLY = os.environ.get("UAV_ENV_FLY")


def identical_episodes(rust: list[dict[str, Any]], python: Any) -> int:
    """Episodes whose every UAV has the same reached flag and length in `rust` (the example's
    --outcomes JSON) and `python` (an `EvalResult` of the same seeds, in order)."""
    return sum(
        [u["reached"] for u in r["uavs"]] == [m["reached"] for m in p.uavs]
        and [u["length"] for u in r["uavs"]] == [m["length"] for m in p.uavs]
        for r, p in zip(rust, python.episodes, strict=True)
    )
