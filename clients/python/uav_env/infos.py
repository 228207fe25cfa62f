"""Infos of ended episodes: the one place each adapter's info dicts are built from
`StepResult.episode_ends`.

Styles:
- "sb3": ``terminal_observation``, ``TimeLimit.truncated`` (a step-limit cut-off rather than a
  true terminal state) and ``metrics`` (Stable-Baselines3's VecEnv contract).
- "final": ``final_obs``, ``final_info`` (holding ``metrics``) and ``metrics`` (Gymnasium's
  SAME_STEP vector-env contract).
- "metrics": ``metrics`` only (the episode's EpisodeMetrics as a dict).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, Literal

import numpy as np

from .results import EpisodeEnd

Style = Literal["sb3", "final", "metrics"]


def end_info(end: EpisodeEnd, style: Style) -> dict[str, Any]:
    """The info dict of one ended episode, in `style` (see the module docstring)."""
    if style == "sb3":
        return {
            "terminal_observation": np.array(end.final_observation),
            "TimeLimit.truncated": end.truncated and not end.terminated,
            "metrics": end.metrics,
        }
    if style == "final":
        return {
            "final_obs": np.array(end.final_observation),
            "final_info": {"metrics": end.metrics},
            "metrics": end.metrics,
        }
    if style == "metrics":
        return {"metrics": end.metrics}
    raise ValueError(f"unknown info style {style!r}")


def end_infos(
    ends: Iterable[EpisodeEnd], slot: Callable[[EpisodeEnd], int], style: Style
) -> dict[int, dict[str, Any]]:
    """{slot(end): its info} for each ended episode (slot: the adapter's index of the end's
    sub-environment or agent)."""
    return {slot(end): end_info(end, style) for end in ends}
