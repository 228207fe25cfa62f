"""Evaluation episodes: whole arena episodes on fixed seeds, the same for every controller.

Arenas run in WAIT mode with autoreset DISABLED, and evaluation episode k is an arena reset with
seed ``seed + k`` (a reset seed fixes the layout, the obstacles and the LiDAR noise stream),
whichever arena runs it and whenever it starts. An episode ends when every UAV of its arena has
reached its target, collided or hit the step limit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from uav_env.vector import VectorClient

from .baselines import Controller
from .scenario import Scenario

#: Base seed of evaluation episodes (episode k: seed + k), away from training's small seeds.
DEFAULT_EVAL_SEED = 1_000_000


@dataclass
class ArenaEpisode:
    """One evaluation episode: its seed and every UAV episode's metrics (by UAV slot)."""

    index: int
    seed: int
    uavs: list[dict[str, Any]]
    steps: int


@dataclass
class EvalResult:
    """The episodes a controller flew, plus a recording of episode 0 if asked for."""

    name: str
    episodes: list[ArenaEpisode]
    wall_s: float
    recording: list[Any] = field(default_factory=list)
    """GetArenaState of episode 0's arena after reset and after every step (with trails)."""
    safety: str | None = None
    """The scenario's safety layer mode ("shield", "monitor"), None when it is off."""


def run_episodes(
    controller: Controller,
    *,
    address: Any = None,
    scenario: Scenario,
    episodes: int = 100,
    arenas: int = 16,
    seed: int = DEFAULT_EVAL_SEED,
    record: bool = False,
    client: VectorClient | None = None,
) -> EvalResult:
    """Flies `episodes` evaluation episodes with `controller` (see the module docstring)."""
    arenas = max(1, min(arenas, episodes))
    own = client is None
    if client is None:
        client = VectorClient(
            address,
            num_arenas=arenas,
            seed=seed,
            autoreset="disabled",
            done_mode="wait",
            **scenario.client_kwargs(),
        )
    began = time.monotonic()
    try:
        controller.bind(client)
        a_count = client.num_arenas
        assigned = list(range(a_count))
        next_episode = a_count
        started = getattr(controller, "episodes_started", None)
        obs, active = client.reset(seeds=[seed + k for k in assigned])
        if started is not None:
            started(list(assigned), [seed + k for k in assigned])
        pending: list[list[Any]] = [[] for _ in range(a_count)]
        steps = np.zeros(a_count, dtype=int)
        done: dict[int, ArenaEpisode] = {}
        recording = []
        if record:
            recording.append(client.arena_state(0, trails=True))
        while len(done) < episodes:
            actions = controller.act(np.asarray(obs), np.asarray(active), client)
            r = client.step(actions)
            steps += 1
            for end in r.episode_ends:
                pending[end.arena].append(end)
            if record and assigned[0] == 0:
                recording.append(client.arena_state(0, trails=True))
            finished = np.flatnonzero(r.arena_done)
            for arena in finished.tolist():
                k = assigned[arena]
                if k < episodes:
                    by_slot = sorted(pending[arena], key=lambda e: e.uav)
                    done[k] = ArenaEpisode(
                        k, seed + k, [e.metrics for e in by_slot], int(steps[arena])
                    )
                pending[arena] = []
                steps[arena] = 0
                assigned[arena] = next_episode
                next_episode += 1
            if finished.size:
                mask = np.zeros(a_count, dtype=bool)
                mask[finished] = True
                seeds = {int(a): seed + assigned[a] for a in finished}
                obs, active = client.reset(mask=mask, seeds=seeds)
                if started is not None:
                    started(list(seeds), list(seeds.values()))
            else:
                obs, active = r.obs, r.active
    finally:
        if own:
            client.close()
        close = getattr(controller, "close", None)
        if close is not None:
            close()
    ordered = [done[k] for k in sorted(done)]
    wall_s = time.monotonic() - began
    return EvalResult(controller.name, ordered, wall_s, recording, safety_mode(scenario))


def safety_mode(scenario: Scenario) -> str | None:
    """The mode of the scenario's `safety` section, None when absent or "off"."""
    mode = (scenario.overrides.get("safety") or {}).get("mode", "off")
    return None if mode == "off" else mode
