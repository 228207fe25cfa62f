"""IPPO and MAPPO on TorchRL: `ClipPPOLoss`, GAE and a collector over `UavTorchRLEnv`.

The environment has batch size [A] (arenas) and the agent group ``"uav"`` of shape [A, U]. The
policy is one `MultiAgentMLP` shared by every UAV and fed each UAV's own observation only
(decentralized execution, as with SB3). The critic is shared too; with ``mappo`` it is
centralized over the arena: each UAV's value is computed from the observations of every UAV of
its arena (centralized training, decentralized execution). Without, it is IPPO.

The PPO details follow SB3's `MlpPolicy`, so the two frameworks train the same algorithm on the
same hyperparameters: a state-independent learned log-std, orthogonal initialization (gain √2,
0.01 on the policy's output layer, 1 on the value's), a squared-error value loss, Adam with
eps 1e-5, advantages normalized per minibatch (here per UAV), observation normalization and
return scaling as `VecNormalize` does, and arena restarts as `SyncedArenas` does. The action
distribution is TanhNormal (TorchRL's bounded Gaussian) where SB3 clips a Gaussian, and the
actor's and the critic's gradients are clipped separately (one joint norm measured worse).

Agent steps = collected frames × U (a frame is one arena step). The run directory holds
``final_model.pt`` (actor, critic and the metadata `load_actor` needs), ``checkpoints/
model_<agent steps>_steps.pt`` (with the optimizer, for ``--resume``), ``tb/`` and the same
``train_config.json``, ``scenario.json`` and ``summary.json`` as SB3 runs.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..torchrl import UavTorchRLEnv
from .callbacks import summarize
from .run import RunConfig, save_atomically, write_summary
from .scenario import save_resolved

GROUP = "uav"
FINAL_MODEL = "final_model.pt"
CHECKPOINT_RE = re.compile(r"model_(\d+)_steps\.pt$")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


class RunningMeanVar:
    """Running per-feature mean and (population) variance, merged batch by batch (Chan et al.),
    starting from a unit-variance prior of weight 1e-4 as SB3's RunningMeanStd."""

    def __init__(self, dim: int | tuple[()] = ()) -> None:
        self.mean, self.var, self.count = np.zeros(dim), np.ones(dim), 1e-4

    def update(self, batch: np.ndarray) -> None:
        n, m, v = len(batch), batch.mean(axis=0), batch.var(axis=0)
        total = self.count + n
        delta = m - self.mean
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total


class ReturnScaler:
    """Divides rewards by the running standard deviation of the discounted return, as SB3's
    `VecNormalize(norm_reward=True)` does (the `normalize_reward` hyperparameter): the critic
    then regresses targets of order 1 whatever the reward's scale."""

    def __init__(self, gamma: float, shape: tuple[int, ...], clip: float = 10.0) -> None:
        self.gamma, self.clip = gamma, clip
        self.returns = np.zeros(shape)
        self.stats = RunningMeanVar()

    def __call__(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        self.returns = self.returns * self.gamma + reward
        self.stats.update(self.returns.ravel())
        self.returns[done] = 0.0
        scaled = reward / np.sqrt(self.stats.var + 1e-8)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)


class ObsNormalizer:
    """Running per-feature mean and variance of the observations, applied as (obs − mean) / std
    clipped to ±10, as SB3's `VecNormalize(norm_obs=True)` (the `normalize_obs` hyperparameter).
    The statistics are saved with the actor, which applies them at evaluation."""

    def __init__(self, dim: int, clip: float = 10.0) -> None:
        self.clip = clip
        self.stats = RunningMeanVar(dim)

    def update(self, obs: np.ndarray) -> None:
        self.stats.update(obs.reshape(-1, self.stats.mean.size))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        out = (obs - self.stats.mean) / np.sqrt(self.stats.var + 1e-8)
        return np.clip(out, -self.clip, self.clip).astype(np.float32)

    def state(self) -> dict[str, Any]:
        st = self.stats
        return {"mean": st.mean.tolist(), "var": st.var.tolist(), "count": st.count}

    def load(self, state: dict[str, Any]) -> None:
        self.stats.mean, self.stats.var = np.asarray(state["mean"]), np.asarray(state["var"])
        self.stats.count = float(state["count"])


class _MetricsEnv(UavTorchRLEnv):
    """`UavTorchRLEnv` that also keeps the EpisodeMetrics of every UAV episode that ends
    (the adapter puts only flags in the tensordict), for the TensorBoard curves, and scales
    the rewards the learner sees with `scaler` when one is set."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ended: list[dict[str, Any]] = []
        self.scaler: ReturnScaler | None = None
        self.normalizer: ObsNormalizer | None = None
        step, reset = self.client.step, self.client.reset

        def recording_step(actions):
            result = step(actions)
            self.ended.extend(e.metrics for e in result.episode_ends if e.metrics)
            if self.scaler is not None:
                done = result.terminated | result.truncated
                result = dataclasses.replace(result, reward=self.scaler(result.reward, done))
            if self.normalizer is not None:
                norm = self.normalizer
                norm.update(result.obs)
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
                self.normalizer.update(obs)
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


class GaussianHead(nn.Module):
    """obs → (loc, scale): the mean from `net`, the scale from one learned log-std per action
    dimension, independent of the state (SB3's `DiagGaussianDistribution`)."""

    def __init__(self, net: nn.Module, act_dim: int, log_std_init: float) -> None:
        super().__init__()
        self.net = net
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(obs)
        return loc, self.log_std.exp().expand_as(loc)


def _orthogonal_init(net: nn.Module, out_gain: float) -> None:
    """SB3's initialization: orthogonal weights (gain √2 in hidden layers, `out_gain` in the
    output layer), zero biases. `MultiAgentMLP` keeps its layers' parameters in ``params``."""
    layers = sorted({key[0] for key in net.params.keys(True, True)}, key=int)
    with torch.no_grad():
        for layer in layers:
            gain = out_gain if layer == layers[-1] else math.sqrt(2)
            nn.init.orthogonal_(net.params[layer, "weight"], gain=gain)
            nn.init.zeros_(net.params[layer, "bias"])


def _networks(obs_dim: int, act_dim: int, uavs: int, h: dict[str, Any], mappo: bool):
    """The actor (a `GaussianHead` over a `MultiAgentMLP`) and the critic, built and
    initialized as SB3's `MlpPolicy` builds its policy and value networks."""
    from torchrl.modules import MultiAgentMLP

    common = {
        "n_agents": uavs,
        "share_params": True,
        "depth": len(h["net_arch"]),
        "num_cells": list(h["net_arch"]),
        "activation_class": ACTIVATIONS[h["activation"]],
    }
    mean = MultiAgentMLP(
        n_agent_inputs=obs_dim, n_agent_outputs=act_dim, centralized=False, **common
    )
    _orthogonal_init(mean, out_gain=0.01)
    critic = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, centralized=mappo, **common)
    _orthogonal_init(critic, out_gain=1.0)
    return GaussianHead(mean, act_dim, h["log_std_init"]), critic


class DeterministicActor(nn.Module):
    """obs [..., U, O] → the policy's mean action tanh(loc) [..., U, D], after the training
    run's observation normalization when it had one."""

    def __init__(self, net: nn.Module, obs_norm: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.net = net
        self.normalizer = None
        if obs_norm is not None:
            self.normalizer = ObsNormalizer(len(obs_norm["mean"]))
            self.normalizer.load(obs_norm)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.normalizer is not None:
            obs = torch.from_numpy(self.normalizer(obs.numpy()))
        loc, _ = self.net(obs)
        return torch.tanh(loc)


def load_actor(path: Path) -> tuple[DeterministicActor, dict[str, Any]]:
    """The deterministic actor and metadata saved by `train` (final model or checkpoint)."""
    saved = torch.load(path, map_location="cpu", weights_only=False)
    meta = saved["meta"]
    actor, _ = _networks(
        meta["obs_dim"], meta["act_dim"], meta["uavs"], meta["hparams"], meta["mappo"]
    )
    actor.load_state_dict(saved["actor"])
    actor.eval()
    return DeterministicActor(actor, saved.get("obs_norm")), meta


def latest_checkpoint(run_dir: Path) -> tuple[Path, int] | None:
    best = None
    for path in (run_dir / "checkpoints").glob("model_*_steps.pt"):
        match = CHECKPOINT_RE.search(path.name)
        if match and (best is None or int(match.group(1)) > best[1]):
            best = (path, int(match.group(1)))
    return best


def train(cfg: RunConfig) -> dict[str, Any]:
    """Trains (or resumes) IPPO / MAPPO as `cfg` says; returns the summary written to disk."""
    import torchrl.collectors
    from tensordict.nn import TensorDictModule
    from torch.utils.tensorboard import SummaryWriter
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.modules import ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    # TorchRL 0.14 renamed SyncDataCollector to Collector.
    collectors = torchrl.collectors
    Collector = getattr(collectors, "Collector", None) or collectors.SyncDataCollector

    h = cfg.hparams
    out = cfg.out
    torch.manual_seed(cfg.seed)
    started = time.monotonic()
    env = _MetricsEnv(
        cfg.address(),
        num_arenas=cfg.arenas,
        seed=cfg.seed,
        group=GROUP,
        stream=cfg.stream,
        failover=cfg.failover,
        sync_arenas=h["sync_arenas"],
        **cfg.scenario.client_kwargs(),
    )
    collector = None
    writer = None
    try:
        cfg.save()
        save_resolved(env.client.spec.scenario_json, out)
        a, u = env.num_arenas, env.uavs_per_arena
        if h["normalize_reward"]:
            env.scaler = ReturnScaler(h["gamma"], (a, u))
        obs_dim, act_dim = env.client.obs_dim, env.client.act_dim
        if h["normalize_obs"]:
            env.normalizer = ObsNormalizer(obs_dim)
        actor_net, critic_net = _networks(obs_dim, act_dim, u, h, cfg.mappo)
        actor = ProbabilisticActor(
            TensorDictModule(
                actor_net,
                in_keys=[(GROUP, "observation")],
                out_keys=[(GROUP, "loc"), (GROUP, "scale")],
            ),
            spec=env.full_action_spec[GROUP, "action"],
            in_keys=[(GROUP, "loc"), (GROUP, "scale")],
            out_keys=[(GROUP, "action")],
            distribution_class=TanhNormal,
            distribution_kwargs={"low": -1.0, "high": 1.0},
            return_log_prob=True,
        )
        critic = TensorDictModule(
            critic_net, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "state_value")]
        )
        loss = ClipPPOLoss(
            actor_network=actor,
            critic_network=critic,
            clip_epsilon=h["clip_range"],
            entropy_coeff=h["ent_coef"],
            critic_coeff=h["vf_coef"],
            normalize_advantage=True,
            loss_critic_type="l2",
            # Advantages are [A, T, U, 1]: normalize each UAV's separately, as TorchRL's
            # multi-agent tutorials do.
            normalize_advantage_exclude_dims=(-2,),
        )
        loss.set_keys(
            reward=(GROUP, "reward"),
            action=(GROUP, "action"),
            value=(GROUP, "state_value"),
            done=(GROUP, "done"),
            terminated=(GROUP, "terminated"),
            sample_log_prob=(GROUP, "action_log_prob"),
        )
        loss.make_value_estimator(ValueEstimators.GAE, gamma=h["gamma"], lmbda=h["gae_lambda"])
        optim = torch.optim.Adam(loss.parameters(), lr=h["learning_rate"], eps=1e-5)

        done_steps = 0
        resumed_from = None
        if cfg.resume:
            found = latest_checkpoint(out)
            source = found[0] if found else out / FINAL_MODEL
            if not source.exists():
                raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'}")
            saved = torch.load(source, map_location="cpu", weights_only=False)
            actor_net.load_state_dict(saved["actor"])
            critic_net.load_state_dict(saved["critic"])
            if "optim" in saved:
                optim.load_state_dict(saved["optim"])
            if env.normalizer is not None and "obs_norm" in saved:
                env.normalizer.load(saved["obs_norm"])
            done_steps = resumed_from = int(saved["agent_steps"])

        frames_per_batch = h["n_steps"] * a
        remaining_frames = max(cfg.timesteps - done_steps, 0) // u
        batches = -(-remaining_frames // frames_per_batch)
        minibatch = max(1, min(h["batch_size"] // u, frames_per_batch))
        meta = {
            "framework": "torchrl",
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "uavs": u,
            "mappo": cfg.mappo,
            "hparams": h,
        }
        writer = SummaryWriter(str(out / "tb" / ("mappo" if cfg.mappo else "ippo")))
        history: list[dict[str, float]] = []
        next_checkpoint = (
            (done_steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            if cfg.checkpoint_every > 0
            else None
        )

        def save(path: Path, with_optim: bool) -> None:
            path.parent.mkdir(parents=True, exist_ok=True)
            state = {
                "meta": meta,
                "actor": actor_net.state_dict(),
                "critic": critic_net.state_dict(),
                "agent_steps": done_steps,
            }
            if env.normalizer is not None:
                state["obs_norm"] = env.normalizer.state()
            if with_optim:
                state["optim"] = optim.state_dict()
            save_atomically(path, lambda partial: torch.save(state, partial))

        if batches > 0:
            collector = Collector(
                env,
                actor,
                frames_per_batch=frames_per_batch,
                total_frames=batches * frames_per_batch,
            )
            buffer = ReplayBuffer(
                storage=LazyTensorStorage(frames_per_batch),
                sampler=SamplerWithoutReplacement(),
                batch_size=minibatch,
            )
            total_updates = batches * h["n_epochs"] * max(frames_per_batch // minibatch, 1)
            progress = None
            if cfg.progress:
                from tqdm import tqdm

                progress = tqdm(total=cfg.timesteps, initial=done_steps, unit="step")
            update = 0
            for data in collector:
                with torch.no_grad():
                    loss.value_estimator(
                        data,
                        params=loss.critic_network_params,
                        target_params=loss.target_critic_network_params,
                    )
                buffer.extend(data.reshape(-1))
                logs: dict[str, list[float]] = {}
                for _ in range(h["n_epochs"]):
                    for _ in range(max(frames_per_batch // minibatch, 1)):
                        if h["lr_schedule"] == "linear":
                            for group in optim.param_groups:
                                group["lr"] = h["learning_rate"] * (1 - update / total_updates)
                        values = loss(buffer.sample())
                        total = (
                            values["loss_objective"]
                            + values["loss_critic"]
                            + values["loss_entropy"]
                        )
                        optim.zero_grad()
                        total.backward()
                        # Clip the actor's and the critic's gradients separately: the
                        # critic's loss is on the scale of the returns (tens here), and one
                        # joint norm would let it shrink every policy step to nothing.
                        nn.utils.clip_grad_norm_(actor_net.parameters(), h["max_grad_norm"])
                        nn.utils.clip_grad_norm_(critic_net.parameters(), h["max_grad_norm"])
                        optim.step()
                        update += 1
                        for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
                            if key in values.keys():
                                logs.setdefault(key, []).append(float(values[key].detach()))
                collector.update_policy_weights_()
                done_steps += data.numel() * u
                value = data[GROUP, "state_value"]
                # GAE writes its targets where its tensor_keys say (the root in torchrl 0.15).
                target = data.get(loss.value_estimator.tensor_keys.value_target)
                explained = 1 - float((target - value).var() / target.var().clamp_min(1e-8))
                for key, vals in logs.items():
                    writer.add_scalar(f"train/{key}", sum(vals) / len(vals), done_steps)
                writer.add_scalar("train/explained_variance", explained, done_steps)
                writer.add_scalar("train/learning_rate", optim.param_groups[0]["lr"], done_steps)
                stats = summarize(env.ended)
                env.ended.clear()
                for key, v in stats.items():
                    writer.add_scalar(f"episode/{key}", v, done_steps)
                if stats:
                    history.append({"timesteps": float(done_steps), **stats})
                if progress is not None:
                    progress.update(data.numel() * u)
                    if stats:
                        progress.set_postfix(
                            success=f"{stats['success_rate']:.2f}",
                            coll=f"{stats['collision_rate']:.2f}",
                        )
                if next_checkpoint is not None and done_steps >= next_checkpoint:
                    save(out / "checkpoints" / f"model_{done_steps}_steps.pt", True)
                    next_checkpoint = (done_steps // cfg.checkpoint_every + 1) * (
                        cfg.checkpoint_every
                    )
            if progress is not None:
                progress.close()
        save(out / FINAL_MODEL, True)
        return write_summary(
            cfg,
            framework="torchrl-mappo" if cfg.mappo else "torchrl-ippo",
            agent_steps=done_steps,
            resumed_from=resumed_from,
            wall_s=time.monotonic() - started,
            history=history,
        )
    finally:
        if writer is not None:
            writer.close()
        if collector is not None:
            collector.shutdown()
        if not env.is_closed:
            env.close()
