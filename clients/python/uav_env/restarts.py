"""`ArenaRestarts`: when to restart the arenas of a RESPAWN-mode batch for training.

In RESPAWN mode an arena that is never reset keeps the obstacles of its first episode forever,
and its UAVs drift out of step until the synchronized crossing that evaluation tests (every UAV
starting at once, all paths crossing at the centre) no longer happens. Restarting an arena once
each of its UAVs has finished an episode gives every arena episode new obstacles and starts all
its UAVs together, as an evaluation episode does. A UAV still flying a respawned episode when its
arena restarts has that episode cut off: the adapters report it as a time-limit truncation, so
PPO bootstraps it instead of treating it as terminal.

Started together, the arenas would stay in step with each other and every rollout would hold one
phase of the episodes only (all starts, or all timeouts); so the first episode of each arena is
cut off at a random step in [1, max_episode_steps], which spreads the arenas over the episode
once and for all.

Used by `uav_env_train.wrappers.SyncedArenas` (SB3, in the training package) and
`uav_env.torchrl.UavTorchRLEnv` (``sync_arenas=True``).
"""

from __future__ import annotations

import numpy as np


class ArenaRestarts:
    """Tracks which UAVs of each arena have ended an episode; says which arenas to restart."""

    def __init__(
        self,
        arenas: int,
        uavs: int,
        max_episode_steps: int,
        seed: int = 0,
        *,
        first_arena: int = 0,
        total_arenas: int | None = None,
    ) -> None:
        """`first_arena` / `total_arenas`: these are arenas [first, first + arenas) of a batch
        of `total_arenas` seeded `seed` (a rank's share in data-parallel training): each
        arena's first cut-off is then the one it gets in the whole batch."""
        self.arenas, self.uavs = arenas, uavs
        self.limit = max(int(max_episode_steps), 1)
        self._first = first_arena
        self._total = arenas if total_arenas is None else total_arenas
        if not 0 <= first_arena <= self._total - arenas:
            raise ValueError(
                f"arenas [{first_arena}, {first_arena + arenas}) are not within {self._total}"
            )
        self._rng = np.random.default_rng(seed)
        self._ended = np.zeros((arenas, uavs), dtype=bool)
        self._countdown = np.zeros(arenas, dtype=np.int64)
        #: Arena restarts so far.
        self.restarts = 0

    def start(self) -> None:
        """All arenas were just reset: forget the ended episodes, draw the first cut-offs."""
        self._ended[:] = False
        draws = self._rng.integers(1, self.limit + 1, size=self._total)
        self._countdown = draws[self._first : self._first + self.arenas].copy()

    def update(self, done: np.ndarray) -> np.ndarray:
        """Records one step's per-UAV ``done`` [A, U]; returns the arenas to restart now [A]."""
        self._ended |= np.asarray(done, dtype=bool).reshape(self.arenas, self.uavs)
        self._countdown -= 1
        restart = self._ended.all(axis=1) | (self._countdown == 0)
        self._ended[restart] = False
        self.restarts += int(restart.sum())
        return restart
