"""Statistics of evaluation episodes with 95% intervals (`scipy.stats`), and the table.

n = evaluation episodes; UAV episodes are U per evaluation episode:

- success: share of UAV episodes that reached their target, Wilson score interval;
- all reached: share of evaluation episodes in which every UAV reached its target, Wilson;
- collisions/episode: collision steps per evaluation episode, summed over its UAVs (a collision
  ends a UAV's episode in every preset, so at most U), mean ± t·s/√n; when none occurred, the
  one-sided "rule of three" bound [0, 3/n];
- path efficiency, time to goal (s) and energy (Σ‖v‖²dt, m²/s): means over UAV episodes that
  reached their target, mean ± t·s/√n;
- min separation (m): the closest approach of two UAVs per evaluation episode, mean ± t·s/√n;
- with the safety layer on (`EvalResult.safety`): interventions/episode, the runs of consecutive
  overridden (shield) or flagged (monitor) steps per evaluation episode, summed over its UAVs,
  and the steps they lasted, mean ± t·s/√n (rule of three when none); "—" for other rows;
- with mapping on (the UAV episodes carry the mapping metrics): explored, the share of the free
  cells the team had observed when the evaluation episode ended (team_exploration_rate of its
  last UAV episode to end), and overlap, the share of the cells observed that two or more UAVs
  observed then, per evaluation episode; UAV map, the share of the free cells known in a UAV's
  fused map when its episode ended, per UAV episode; each mean ± t·s/√n; "—" for other rows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.stats

from .episodes import EvalResult

CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    """A point estimate with a 95% interval over n samples."""

    value: float
    low: float
    high: float
    n: int

    def format(self, digits: int = 3, scale: float = 1.0) -> str:
        if not math.isfinite(self.value):
            return "—"
        v, lo, hi = (x * scale for x in (self.value, self.low, self.high))
        return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"

    def to_dict(self) -> dict[str, float]:
        return {"value": self.value, "low": self.low, "high": self.high, "n": self.n}


def wilson(successes: int, n: int) -> Estimate:
    """Share with its 95% Wilson score interval (`scipy.stats.binomtest`)."""
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    ci = scipy.stats.binomtest(successes, n).proportion_ci(CONFIDENCE, method="wilson")
    return Estimate(successes / n, max(0.0, ci.low), min(1.0, ci.high), n)


def mean_interval(values: Sequence[float], *, counts: bool = False) -> Estimate:
    """Mean with its 95% Student t interval (`scipy.stats.t`, mean ± t·s/√n); for non-negative
    counts that are all zero, the rule-of-three bound."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    mean = float(v.mean())
    if counts and not v.any():
        return Estimate(0.0, 0.0, 3.0 / n, n)
    if n == 1:
        return Estimate(mean, math.nan, math.nan, 1)
    half = (
        float(scipy.stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1)) * float(v.std(ddof=1)) / math.sqrt(n)
    )
    low = mean - half
    return Estimate(mean, max(low, 0.0) if counts else low, mean + half, n)


#: Statistic name → (column title, digits, scale).
COLUMNS = {
    "success": ("success %", 1, 100.0),
    "all_reached": ("all reached %", 1, 100.0),
    "collisions": ("collisions/ep", 3, 1.0),
    "path_efficiency": ("path eff.", 3, 1.0),
    "time_to_goal_s": ("time to goal s", 2, 1.0),
    "min_separation_m": ("min sep. m", 2, 1.0),
    "energy": ("energy m²/s", 1, 1.0),
}
#: Columns of rows evaluated with the safety layer on, shown when a table has such a row.
SAFETY_COLUMNS = {
    "interventions": ("DAA interventions/ep", 2, 1.0),
    "intervention_steps": ("DAA steps/ep", 1, 1.0),
}


#: Columns of rows whose scenario maps, shown when a table has such a row.
MAPPING_COLUMNS = {
    "explored": ("explored %", 1, 100.0),
    "overlap": ("overlap %", 1, 100.0),
    "uav_map": ("UAV map %", 1, 100.0),
}


def statistics(result: EvalResult) -> dict[str, Estimate]:
    """The table's statistics of one controller's episodes (see the module docstring)."""
    uav = [m for ep in result.episodes for m in ep.uavs]
    reached = [m for m in uav if m["reached"]]
    separations = []
    for ep in result.episodes:
        finite = [m["min_separation_m"] for m in ep.uavs if math.isfinite(m["min_separation_m"])]
        separations.append(min(finite) if finite else math.nan)
    return {
        "success": wilson(len(reached), len(uav)),
        "all_reached": wilson(
            sum(all(m["reached"] for m in ep.uavs) for ep in result.episodes),
            len(result.episodes),
        ),
        "collisions": mean_interval(
            [sum(m["collisions"] for m in ep.uavs) for ep in result.episodes], counts=True
        ),
        "path_efficiency": mean_interval([m["path_efficiency"] for m in reached]),
        "time_to_goal_s": mean_interval([m["time_to_goal_s"] for m in reached]),
        "min_separation_m": mean_interval(separations),
        "energy": mean_interval([m["energy"] for m in reached]),
        **(_safety_statistics(result) if result.safety else {}),
        **(_mapping_statistics(result) if mapped(result) else {}),
    }


def mapped(result: EvalResult) -> bool:
    """Whether the scenario mapped: every UAV episode carries the mapping metrics."""
    uav = [m for ep in result.episodes for m in ep.uavs]
    return bool(uav) and all("exploration_rate" in m for m in uav)


def _mapping_statistics(result: EvalResult) -> dict[str, Estimate]:
    # The team's record spans the arena episode, so its last UAV episode to end has it complete.
    last = [max(ep.uavs, key=lambda m: m["length"]) for ep in result.episodes if ep.uavs]
    return {
        "explored": mean_interval([m["team_exploration_rate"] for m in last]),
        "overlap": mean_interval([m["overlap"] for m in last]),
        "uav_map": mean_interval(
            [m["exploration_rate"] for ep in result.episodes for m in ep.uavs]
        ),
    }


def _safety_statistics(result: EvalResult) -> dict[str, Estimate]:
    def per_episode(key: str) -> Estimate:
        return mean_interval([sum(m[key] for m in ep.uavs) for ep in result.episodes], counts=True)

    return {
        "interventions": per_episode("interventions"),
        "intervention_steps": per_episode("intervention_steps"),
    }


def failures(result: EvalResult) -> dict[str, int]:
    """UAV episodes that did not reach their target, by cause (collision kind or timeout)."""
    out = {"uav": 0, "obstacle": 0, "wall": 0, "timeout": 0}
    for ep in result.episodes:
        for m in ep.uavs:
            if m["reached"]:
                continue
            kind = m["collision_kind"] if m["collided"] else "timeout"
            out[kind if kind in out else "timeout"] += 1
    return out


def format_failures(results: list[EvalResult]) -> str:
    """One line per controller: how its failed UAV episodes failed."""
    lines = []
    for r in results:
        f = failures(r)
        total = sum(len(ep.uavs) for ep in r.episodes)
        parts = ", ".join(f"{k} {v}" for k, v in f.items())
        lines.append(f"  {r.name}: {sum(f.values())}/{total} UAV episodes failed ({parts})")
    return "failures (collided with uav/obstacle/wall, or timed out):\n" + "\n".join(lines)


def format_table(rows: list[tuple[str, dict[str, Estimate]]], *, markdown: bool = False) -> str:
    """Rows of (policy, statistics) as aligned text, or a Markdown table (with the safety and
    the mapping columns when a row has them)."""
    columns = dict(COLUMNS)
    for extra in (SAFETY_COLUMNS, MAPPING_COLUMNS):
        if any(k in stats for _, stats in rows for k in extra):
            columns.update(extra)
    header = ["policy", *(c[0] for c in columns.values())]
    body = [
        [name, *(stats[k].format(d, s) if k in stats else "—" for k, (_, d, s) in columns.items())]
        for name, stats in rows
    ]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in body]
        return "\n".join(lines)
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
    fmt = lambda r: "  ".join(  # noqa: E731
        c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))
    )
    return "\n".join([fmt(header), "  ".join("-" * w for w in widths), *map(fmt, body)])
