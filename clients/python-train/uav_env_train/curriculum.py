"""A staged curriculum over the scenarios of a mixed run (``uav-env-train --mix ... --curriculum``),
after Long et al. (ICRA 2018), who train one policy first on simple scenarios and then on all.

The scenarios are ``--scenario`` then each ``--mix``, in order. Without a curriculum one stage
trains on all of them at once for the whole budget. With it, the budget is cut into as many
equal stages as there are scenarios, and stage k trains on the first k + 1 at once: each stage
adds the next scenario and keeps the earlier ones, so what was learned first is still trained
on (a policy that only ever sees the last, hardest scenario forgets the easy ones).

TorchRL trains one scenario per rank (`uav_env_train.torchrl_train`): in each stage the ranks
split that stage's scenarios as a mix does (`stage_scenarios`), so the world size must be a
multiple of every stage's scenario count (2 scenarios: 2, 4, ...; 3: 6, 12, ...).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .distributed import shard_scenarios


@dataclass(frozen=True)
class Stage:
    """Train on the scenarios at `scenarios` (indices into ``[scenario, *mix]``) until the run
    has taken `end` agent steps in all."""

    scenarios: tuple[int, ...]
    end: int


def stages(scenarios: int, timesteps: int, curriculum: bool) -> list[Stage]:
    """The stages of a run over `scenarios` scenarios and `timesteps` agent steps."""
    if not curriculum or scenarios == 1:
        return [Stage(tuple(range(scenarios)), timesteps)]
    return [Stage(tuple(range(k + 1)), timesteps * (k + 1) // scenarios) for k in range(scenarios)]


def stage_scenarios(plan: list[Stage], world: int, rank: int) -> list[int]:
    """Per stage of `plan`, the scenario `rank` of `world` trains (one per rank, the stage's
    scenarios split into equal blocks of consecutive ranks, as `shard_scenarios` splits a mix).
    ValueError naming the stage whose scenario count does not divide the world size."""
    out = []
    for k, stage in enumerate(plan):
        try:
            out.append(stage.scenarios[shard_scenarios(len(stage.scenarios), world, rank)])
        except ValueError as e:
            where = f" (stage {k + 1} of {len(plan)})" if len(plan) > 1 else ""
            raise ValueError(f"{e}{where}") from None
    return out


class RunProgress:
    """A learning-rate schedule over the whole run for SB3, which calls it with the progress
    remaining of the current ``learn`` call (1 at its start, 0 at its end): a stage's ``learn``
    ends at `end` of the run's `total` agent steps, so its progress ``p`` is the run's
    ``1 - (1 - p) · end / total``. Picklable (SB3 saves the schedule with the model)."""

    def __init__(self, schedule: Callable[[float], float], end: int, total: int) -> None:
        self.schedule = schedule
        self.fraction = end / total

    def __call__(self, progress_remaining: float) -> float:
        return self.schedule(1.0 - (1.0 - progress_remaining) * self.fraction)


__all__ = ["RunProgress", "Stage", "stage_scenarios", "stages"]
