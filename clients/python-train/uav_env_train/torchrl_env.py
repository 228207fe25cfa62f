"""The TorchRL trainer's environment: `UavTorchRLEnv` with episode metrics, return scaling and
observation normalization (merged over ranks), opened on one rank's scenario and its share of
arenas and servers."""

from __future__ import annotations

import dataclasses
from typing import Any

from uav_env.connection import DEFAULT_TIMEOUT
from uav_env.restarts import ArenaRestarts
from uav_env.server import LocalServer
from uav_env.torchrl import UavTorchRLEnv

from .distributed import Ranks, connect_shard, shard_servers
from .normalization import MomentsMerger, ObsNormalizer, ReturnScaler, update_together
from .run import RunConfig
from .scenario import Scenario

#: The agent group of the TorchRL environment.
GROUP = "uav"
#: The scenario override that makes the server send each arena's global state.
GLOBAL_STATE = {"observation": {"global_state": True}}


class TrainingEnv(UavTorchRLEnv):
    """`UavTorchRLEnv` that also keeps the EpisodeMetrics of every UAV episode that ends
    (the adapter puts only flags in the tensordict), for the TensorBoard curves, scales the
    rewards the learner sees with `scaler` and normalizes observations with `normalizer` when
    they are set.

    Both statistics are updated once per step, from that step's rewards and observations, and
    never on a reset: a reset happens on one rank and not on another (arena restarts), and in a
    distributed run every update is a collective that every rank must join in the same order.
    Reset observations are normalized with the statistics as they stand."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ended: list[dict[str, Any]] = []
        self.scaler: ReturnScaler | None = None
        self.normalizer: ObsNormalizer | None = None
        #: Merges batch moments over ranks (`Ranks.merge_moments`); None: this process only.
        self.merger: MomentsMerger | None = None
        step, reset = self.client.step, self.client.reset

        def recording_step(actions):
            result = step(actions)
            self.ended.extend(e.metrics for e in result.episode_ends if e.metrics)
            # Both statistics take this step's batch together: one merge over the ranks.
            batches = []
            if self.scaler is not None:
                batches.append((self.scaler.stats, self.scaler.accumulate(result.reward)))
            if self.normalizer is not None:
                batches.append((self.normalizer.stats, self.normalizer.rows(result.obs)))
            update_together(batches, self.merger)
            if self.scaler is not None:
                done = result.terminated | result.truncated
                result = dataclasses.replace(result, reward=self.scaler.scale(result.reward, done))
            if self.normalizer is not None:
                norm = self.normalizer
                result = dataclasses.replace(
                    result,
                    obs=norm(result.obs),
                    episode_ends=[
                        dataclasses.replace(e, final_observation=norm(e.final_observation))
                        for e in result.episode_ends
                    ],
                )
            return result

        def normalized_reset(*args, **kwargs):
            obs, active = reset(*args, **kwargs)
            if self.normalizer is not None:
                obs = self.normalizer(obs)
            return obs, active

        self.client.reset = normalized_reset  # type: ignore[method-assign]
        self.client.step = recording_step  # type: ignore[method-assign]

    def _step(self, tensordict):
        out = super()._step(tensordict)
        if self.scaler is not None:
            # Episodes cut off by an arena restart end here too, not only the server's.
            done = out.get((self.group, "done")).reshape(self.scaler.returns.shape).numpy()
            self.scaler.returns[done] = 0.0
        return out


def open_env(
    cfg: RunConfig, scenario: Scenario, ranks: Ranks, first_arena: int, arenas: int, threads: int
):
    """This rank's environment of `scenario` over its servers (its share of ``--server``, else
    a LocalServer of its own), and what to close after it."""
    owned: list[Any] = []
    address: Any = None
    if cfg.servers:
        address = connect_shard(
            shard_servers(cfg.servers, ranks.world, ranks.rank), DEFAULT_TIMEOUT
        )
        owned.extend(address)
    elif ranks.distributed:
        # Each rank steps its arenas on its own server, sized to its share of the CPUs.
        server = LocalServer(args=["--threads", str(threads)])
        owned.append(server)
        address = server.address
    if cfg.mappo and cfg.critic == "state":
        # The state critic reads the server's global state of each arena.
        scenario = scenario.with_overrides(GLOBAL_STATE)
    try:
        env = TrainingEnv(
            address,
            num_arenas=arenas,
            seed=cfg.seed + first_arena,
            group=GROUP,
            stream=cfg.stream,
            failover=cfg.failover,
            sync_arenas=cfg.hparams["sync_arenas"],
            **scenario.client_kwargs(),
        )
    except BaseException:
        for item in owned:
            item.close()
        raise
    if env.restarts is not None:
        # The cut-offs the whole batch's arenas get, not those of a batch of this share alone.
        env.restarts = ArenaRestarts(
            arenas,
            env.uavs_per_arena,
            env.client.spec.max_episode_steps,
            cfg.seed,
            first_arena=first_arena,
            total_arenas=cfg.arenas,
        )
    return env, owned
