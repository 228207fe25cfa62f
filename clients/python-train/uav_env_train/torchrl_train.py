"""IPPO and MAPPO on TorchRL: `ClipPPOLoss`, GAE and a collector over `UavTorchRLEnv`.

The environment has batch size [A] (arenas) and the agent group ``"uav"`` of shape [A, U]. The
policy is one `MultiAgentMLP` shared by every UAV and fed each UAV's own observation only
(decentralized execution, as with SB3). The critic is shared too; with ``mappo`` it is
centralized over the arena (centralized training, decentralized execution), reading
(``--critic``) either the observations of every UAV of its arena (``obs``, the default) or the
server's global state of the arena (``state``: every UAV's and obstacle's true position and
velocity, ``("uav", "state")``, which the scenario then turns on with
``observation.global_state``) with the UAV's own observation (`torchrl_nets.StateCritic`).
The actor's only input is ``("uav", "observation")`` whatever the critic (`modules`). Without
``mappo`` it is IPPO.

The PPO details follow SB3's `MlpPolicy`, so the two frameworks train the same algorithm on the
same hyperparameters: a state-independent learned log-std, orthogonal initialization (gain √2,
0.01 on the policy's output layer, 1 on the value's), a squared-error value loss, Adam with
eps 1e-5, advantages normalized per minibatch (here per UAV), observation normalization and
return scaling as `VecNormalize` does, and arena restarts as `SyncedArenas` does. The action
distribution is TanhNormal (TorchRL's bounded Gaussian) where SB3 clips a Gaussian, and the
actor's and the critic's gradients are clipped separately (one joint norm measured worse).

Data-parallel (``--distributed`` under torchrun, `uav_env_train.distributed`): every rank
collects n_steps on its own equal share of the arenas (arena i seeded seed + i wherever it
runs), the actor's and the critic's gradients are averaged over the ranks (one all-reduce per
minibatch), the observation and return statistics are merged over all ranks at every step,
and advantages are standardized over the W local minibatches together, so each update is the
one a single process makes on the whole batch. After every update the ranks compare SHA-256
digests of their parameters and stop if they differ. Rank 0 writes every file; a restarted
group (torchrun ``--max-restarts``) resumes from rank 0's last checkpoint, broadcast to every
rank.

With ``--mix`` (under torchrun only) the ranks split the scenarios as they split the arenas:
rank r trains scenario ``r·S // W`` of the S (``--scenario``, then each ``--mix``), so the
gradient every update averages is over every scenario's experience in proportion to its
arenas, as one SB3 `ScenarioMix` batch is. The scenarios must give the same UAVs per arena and
the same observation layout and action (checked on every rank after the sessions open: the
[A, U] agent group, MAPPO's critic and the minibatch split all depend on U). The statistics
are merged over every rank, so one normalization serves the whole mix, as in SB3.

Agent steps = collected frames × U (a frame is one arena step), summed over ranks. The run
directory holds ``final_model.pt`` (actor, critic and the metadata `load_actor` needs),
``checkpoints/model_<agent steps>_steps.pt`` (with the optimizer, for ``--resume``), ``tb/``
and the same ``train_config.json``, ``scenario.json`` and ``summary.json`` as SB3 runs.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn
from uav_env.spaces import layout_signature

from .callbacks import summarize
from .conv1d import split_layout
from .curriculum import stage_scenarios, stages
from .distributed import (
    Ranks,
    default_threads,
    digest,
    resolve_device,
    shard_arenas,
)
from .families import check_family
from .normalization import ObsNormalizer, ReturnScaler
from .run import CHECKPOINTS, RunConfig, latest_checkpoint, save_atomically, write_summary
from .scenario import SCENARIO_FILE, save_resolved
from .torchrl_env import GROUP, open_env
from .torchrl_nets import networks

FINAL_MODEL = "final_model.pt"


def _shape(spec) -> tuple[int, int, str]:
    """What the ranks of a mix must share: UAVs per arena, action length, observation layout."""
    return spec.uavs_per_arena, spec.act_dim, layout_signature(spec)


def check_mix(opened: list[tuple[int, str, tuple[int, int, str]]], names: list[str]) -> None:
    """Refuses (on every rank, which all hold the same `opened`: each rank's scenario index,
    resolved scenario and `_shape`) a mix whose scenarios differ in what one IPPO/MAPPO batch
    needs alike: the UAVs per arena (the [A, U] agent group, MAPPO's critic, the minibatch
    split) and each UAV's observation layout and action."""
    first_k, _, first = opened[0]
    for k, _, shape in opened[1:]:
        if shape != first:
            what = (
                f"UAVs per arena ({shape[0]} and {first[0]})"
                if shape[0] != first[0]
                else "observations or actions"
            )
            raise SystemExit(
                f"uav-env-train: --mix: {names[k]} and {names[first_k]} differ in {what}; "
                "TorchRL trains a mix of scenarios with the same UAVs per arena and the same "
                "observations and actions"
            )


def _switch(env, owned: list[Any], opened: tuple[Any, list[Any]]):
    """A curriculum stage's new environment `opened` (env, what to close after it) in place of
    `env`: the normalization statistics go on (merged over ranks as before), the returns of
    the episodes `env` leaves unfinished start again; `env` and `owned` are closed."""
    new, new_owned = opened
    new.merger, new.normalizer, new.scaler = env.merger, env.normalizer, env.scaler
    if new.scaler is not None:
        new.scaler.returns[:] = 0.0
    env.close()
    for item in owned:
        item.close()
    return new, new_owned


def modules(actor_net: nn.Module, critic_net: nn.Module, critic_input: str, action_spec):
    """The TensorDict actor (a `ProbabilisticActor` over `actor_net`, reading only
    ``(GROUP, "observation")``) and critic (reading the observation, and ``(GROUP, "state")``
    too when `critic_input` is ``"state"``) the loss and the collector use."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    actor = ProbabilisticActor(
        TensorDictModule(
            actor_net,
            in_keys=[(GROUP, "observation")],
            out_keys=[(GROUP, "loc"), (GROUP, "scale")],
        ),
        spec=action_spec,
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )
    critic_keys = [(GROUP, "observation")]
    if critic_input == "state":
        critic_keys.append((GROUP, "state"))
    critic = TensorDictModule(critic_net, in_keys=critic_keys, out_keys=[(GROUP, "state_value")])
    return actor, critic


def train(cfg: RunConfig) -> dict[str, Any]:
    """Trains (or resumes) IPPO / MAPPO as `cfg` says, as one rank of a torchrun group when
    ``cfg.distributed``; returns the summary (rank 0 writes it and every other file)."""
    import torchrl.collectors
    from torch.utils.tensorboard import SummaryWriter
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    # TorchRL 0.14 renamed SyncDataCollector to Collector.
    collectors = torchrl.collectors
    Collector = getattr(collectors, "Collector", None) or collectors.SyncDataCollector

    h = cfg.hparams
    out = cfg.out
    ranks = Ranks.from_env() if cfg.distributed else Ranks()
    scenarios = cfg.scenarios()
    plan = stages(len(scenarios), cfg.timesteps, cfg.curriculum)
    try:
        first_arena, arenas = shard_arenas(cfg.arenas, ranks.world, ranks.rank)
        # Per stage (one without --curriculum), the scenario this rank trains.
        assigned = stage_scenarios(plan, ranks.world, ranks.rank)
        device = resolve_device(cfg.device, ranks.local_rank)
    except ValueError as e:
        raise SystemExit(f"uav-env-train: {e}") from None
    threads = cfg.threads or default_threads(ranks.local_world)
    torch.manual_seed(cfg.seed)
    started = time.monotonic()
    if ranks.distributed:
        ranks.open(device)
    env = collector = writer = None
    owned: list[Any] = []
    try:
        mine = assigned[0]
        env, owned = open_env(cfg, scenarios[mine], ranks, first_arena, arenas, threads)
        a, u = env.num_arenas, env.uavs_per_arena
        opened = ranks.gather((mine, env.client.spec.scenario_json, _shape(env.client.spec)))
        check_mix(opened, [s.describe() for s in scenarios])
        frames_per_batch = h["n_steps"] * a
        global_frames_per_batch = frames_per_batch * ranks.world
        global_minibatch = max(1, min(h["batch_size"] // u, global_frames_per_batch))
        if global_minibatch % ranks.world:
            raise SystemExit(
                f"uav-env-train: a minibatch of {global_minibatch} arena steps (batch_size "
                f"{h['batch_size']} / {u} UAVs) does not split evenly over {ranks.world} ranks"
            )
        minibatch = global_minibatch // ranks.world
        minibatches = max(global_frames_per_batch // global_minibatch, 1)
        saved_scenarios: set[int] = set()

        def save_scenarios() -> None:
            """Each scenario of `opened` not saved yet, as its first rank resolved it."""
            for k, scenario_json, _ in opened:
                if k not in saved_scenarios:
                    saved_scenarios.add(k)
                    name = f"scenario_mix{k}.json" if k else SCENARIO_FILE
                    save_resolved(scenario_json, out, name=name)

        if ranks.main:
            cfg.save()
            save_scenarios()
        env.merger = ranks.merge_moments if ranks.distributed else None
        if h["normalize_reward"]:
            env.scaler = ReturnScaler(h["gamma"], (a, u))
        obs_dim, act_dim = env.client.obs_dim, env.client.act_dim
        if h["normalize_obs"]:
            env.normalizer = ObsNormalizer(obs_dim)
        split = None
        if cfg.policy == "conv1d":
            check_family(
                cfg.policy,
                framework="torchrl",
                independent=False,
                history=env.client.layout.history_frames,
            )
            scans, rest = split_layout(env.client.layout)
            split = {"scans": [list(s) for s in scans], "rest": rest}
        state_critic = cfg.mappo and cfg.critic == "state"
        state_dim = env.client.state_dim
        if state_critic and state_dim == 0:
            raise SystemExit(
                "uav-env-train: --critic state: the server sent no global state "
                "(observation.global_state is off in the scenario it runs)"
            )
        critic_input = "state" if state_critic else "obs"
        actor_net, critic_net = networks(
            obs_dim, act_dim, u, h, cfg.mappo, split, critic_input, state_dim
        )
        actor_net, critic_net = actor_net.to(device), critic_net.to(device)
        # Every rank starts from rank 0's networks (built from the same seed anyway); the
        # averaged gradients keep them equal (checked after every update).
        ranks.broadcast_parameters([*actor_net.parameters(), *critic_net.parameters()])
        if ranks.rank > 0:
            # Each rank its own action noise and minibatch order.
            torch.manual_seed(cfg.seed + 7919 * ranks.rank)

        actor, critic = modules(
            actor_net, critic_net, critic_input, env.full_action_spec[GROUP, "action"]
        )
        loss = ClipPPOLoss(
            actor_network=actor,
            critic_network=critic,
            clip_epsilon=h["clip_range"],
            entropy_coeff=h["ent_coef"],
            critic_coeff=h["vf_coef"],
            # Over several ranks, advantages are standardized over all ranks' minibatches
            # (`Ranks.standardize_advantages`) before the loss sees them.
            normalize_advantage=not ranks.distributed,
            loss_critic_type="l2",
            # Advantages are [A, T, U, 1]: normalize each UAV's separately, as TorchRL's
            # multi-agent tutorials do.
            normalize_advantage_exclude_dims=(-2,),
            # The networks are called as they are: their parameters are the ones whose
            # gradients the ranks average (`Ranks.average_gradients`).
            functional=False,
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
        params = [*actor_net.parameters(), *critic_net.parameters()]
        optim = torch.optim.Adam(params, lr=h["learning_rate"], eps=1e-5)

        done_steps = 0
        resumed_from = None
        resume = cfg.resume or ranks.restarts > 0
        if resume:
            saved = None
            if ranks.main:
                found = latest_checkpoint(out, ".pt")
                source = found[0] if found else out / FINAL_MODEL
                if source.exists():
                    saved = torch.load(source, map_location="cpu", weights_only=False)
            # Rank 0's checkpoint on every rank: other machines need no copy of the run dir.
            saved = ranks.broadcast(saved)
            if saved is None and cfg.resume:
                raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'}")
            if saved is not None:
                actor_net.load_state_dict(saved["actor"])
                critic_net.load_state_dict(saved["critic"])
                if "optim" in saved:
                    optim.load_state_dict(saved["optim"])
                if env.normalizer is not None and "obs_norm" in saved:
                    env.normalizer.load(saved["obs_norm"])
                if env.scaler is not None and "return_norm" in saved:
                    env.scaler.stats.load(saved["return_norm"])
                done_steps = resumed_from = int(saved["agent_steps"])

        def batches_to(end: int, done: int) -> int:
            """Updates that take a run at `done` agent steps to `end` (or just past it)."""
            return -(-(max(end - done, 0) // u) // global_frames_per_batch)

        # Per stage, its updates (the run's in one stage without --curriculum).
        stage_batches, reached = [], done_steps
        for stage in plan:
            stage_batches.append(batches_to(stage.end, reached))
            reached += stage_batches[-1] * global_frames_per_batch * u
        batches = sum(stage_batches)
        meta = {
            "framework": "torchrl",
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "uavs": u,
            "mappo": cfg.mappo,
            "critic": critic_input,
            "state_dim": state_dim if state_critic else 0,
            "hparams": h,
            "policy": cfg.policy,
            "split": split,
        }
        if ranks.main:
            kind = ("mappo-state" if state_critic else "mappo") if cfg.mappo else "ippo"
            writer = SummaryWriter(str(out / "tb" / kind))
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
                "actor": {k: v.cpu() for k, v in actor_net.state_dict().items()},
                "critic": {k: v.cpu() for k, v in critic_net.state_dict().items()},
                "agent_steps": done_steps,
            }
            if env.normalizer is not None:
                state["obs_norm"] = env.normalizer.state()
            if env.scaler is not None:
                state["return_norm"] = env.scaler.stats.state()
            if with_optim:
                state["optim"] = optim.state_dict()
            save_atomically(path, lambda partial: torch.save(state, partial))

        def parameters_digest() -> str:
            return digest(
                {
                    **{f"actor.{k}": v for k, v in actor_net.state_dict().items()},
                    **{f"critic.{k}": v for k, v in critic_net.state_dict().items()},
                }
            )

        in_sync_updates, last_digest = 0, parameters_digest()
        stage_log: list[dict[str, Any]] = []
        ranks.check_same(last_digest, "parameters at the start")
        loop_started = time.monotonic()
        # Seconds this rank spent collecting, updating, and checking/gathering after updates.
        timing = {"collect_s": 0.0, "update_s": 0.0, "sync_s": 0.0}
        if batches > 0:
            buffer = ReplayBuffer(
                storage=LazyTensorStorage(frames_per_batch, device=device),
                sampler=SamplerWithoutReplacement(),
                batch_size=minibatch,
            )
            total_updates = batches * h["n_epochs"] * minibatches
            schedule = None
            if h["lr_schedule"] == "linear":
                # From the preset's rate down to 0 over this run's updates (a resumed run's
                # remaining ones), whatever rate a resumed optimizer was saved at.
                for group in optim.param_groups:
                    group["initial_lr"] = h["learning_rate"]
                schedule = torch.optim.lr_scheduler.LambdaLR(optim, lambda k: 1 - k / total_updates)
            progress = None
            if cfg.progress and ranks.main:
                from tqdm import tqdm

                progress = tqdm(total=cfg.timesteps, initial=done_steps, unit="step")
            advantage_key = loss.tensor_keys.advantage
            for index, stage in enumerate(plan):
                if stage_batches[index] == 0:
                    continue
                if len(plan) > 1:
                    if assigned[index] != mine:
                        mine = assigned[index]
                        new = open_env(cfg, scenarios[mine], ranks, first_arena, arenas, threads)
                        env, owned = _switch(env, owned, new)
                    opened = ranks.gather(
                        (mine, env.client.spec.scenario_json, _shape(env.client.spec))
                    )
                    check_mix(opened, [s.describe() for s in scenarios])
                    if ranks.main:
                        save_scenarios()
                begin = done_steps
                # Endless (-1): a collector that reaches its total closes the environment,
                # which the next stage may go on with; this stage takes its updates' worth.
                collector = Collector(
                    env,
                    actor,
                    frames_per_batch=frames_per_batch,
                    total_frames=-1,
                    env_device="cpu",
                    policy_device=device,
                    storing_device=device,
                )
                mark = time.monotonic()
                for data in itertools.islice(collector, stage_batches[index]):
                    timing["collect_s"] += time.monotonic() - mark
                    mark = time.monotonic()
                    with torch.no_grad():
                        loss.value_estimator(data)
                    buffer.extend(data.reshape(-1))
                    logs: dict[str, list[float]] = {}
                    for _ in range(h["n_epochs"]):
                        samples = [buffer.sample() for _ in range(minibatches)]
                        if ranks.distributed:
                            advantages = [sample.get(advantage_key) for sample in samples]
                            for sample, adv in zip(
                                samples, ranks.standardize_advantages(advantages), strict=True
                            ):
                                sample.set(advantage_key, adv)
                        for sample in samples:
                            values = loss(sample)
                            total = (
                                values["loss_objective"]
                                + values["loss_critic"]
                                + values["loss_entropy"]
                            )
                            optim.zero_grad()
                            total.backward()
                            ranks.average_gradients(params)
                            # Clip the actor's and the critic's gradients separately: the
                            # critic's loss is on the scale of the returns (tens here), and one
                            # joint norm would let it shrink every policy step to nothing.
                            nn.utils.clip_grad_norm_(actor_net.parameters(), h["max_grad_norm"])
                            nn.utils.clip_grad_norm_(critic_net.parameters(), h["max_grad_norm"])
                            last_lr = optim.param_groups[0]["lr"]
                            optim.step()
                            if schedule is not None:
                                schedule.step()
                            for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
                                if key in values.keys():
                                    logs.setdefault(key, []).append(float(values[key].detach()))
                    collector.update_policy_weights_()
                    timing["update_s"] += time.monotonic() - mark
                    mark = time.monotonic()
                    # Every rank collects the same number of frames (equal shares).
                    frames = data.numel() * ranks.world
                    done_steps += frames * u
                    last_digest = parameters_digest()
                    ranks.check_same(last_digest, f"parameters after {done_steps} agent steps")
                    in_sync_updates += 1
                    ended = [m for part in ranks.gather(env.ended) for m in part]
                    env.ended.clear()
                    timing["sync_s"] += time.monotonic() - mark
                    if not ranks.main:
                        mark = time.monotonic()
                        continue
                    value = data[GROUP, "state_value"]
                    # GAE writes its targets where its tensor_keys say (the root in torchrl 0.15).
                    target = data.get(loss.value_estimator.tensor_keys.value_target)
                    explained = 1 - float((target - value).var() / target.var().clamp_min(1e-8))
                    for key, vals in logs.items():
                        writer.add_scalar(f"train/{key}", sum(vals) / len(vals), done_steps)
                    writer.add_scalar("train/explained_variance", explained, done_steps)
                    writer.add_scalar("train/learning_rate", last_lr, done_steps)
                    stats = summarize(ended)
                    for key, v in stats.items():
                        writer.add_scalar(f"episode/{key}", v, done_steps)
                    if stats:
                        wall = round(time.monotonic() - started, 1)
                        history.append({"timesteps": float(done_steps), "wall_s": wall, **stats})
                    if progress is not None:
                        progress.update(frames * u)
                        if stats:
                            progress.set_postfix(
                                success=f"{stats['success_rate']:.2f}",
                                coll=f"{stats['collision_rate']:.2f}",
                            )
                    if next_checkpoint is not None and done_steps >= next_checkpoint:
                        save(out / CHECKPOINTS / f"model_{done_steps}_steps.pt", True)
                        next_checkpoint = (done_steps // cfg.checkpoint_every + 1) * (
                            cfg.checkpoint_every
                        )
                    mark = time.monotonic()
                collector.shutdown(close_env=False)
                collector = None
                stage_log.append(
                    {
                        "scenarios": [scenarios[k].describe() for k in stage.scenarios],
                        "rank_scenarios": [k for k, _, _ in opened],
                        "start": begin,
                        "end": done_steps,
                    }
                )
            if progress is not None:
                progress.close()
        learner = {
            "world_size": ranks.world,
            "rank_scenarios": [k for k, _, _ in opened],
            "arenas_per_rank": a,
            "device": str(device),
            "torch_threads": torch.get_num_threads(),
            "samples_per_update": global_frames_per_batch * u,
            "minibatches_per_epoch": minibatches,
            "parameter_bytes": sum(p.numel() * p.element_size() for p in params),
            "updates_in_sync": in_sync_updates,
            "parameters_sha256": last_digest,
            "restarts": ranks.restarts,
            "train_loop_s": round(time.monotonic() - loop_started, 2),
            **{k: round(v, 2) for k, v in timing.items()},
        }
        if not ranks.main:
            return {"agent_steps": done_steps, "learner": learner}
        save(out / FINAL_MODEL, True)
        return write_summary(
            cfg,
            framework="torchrl-mappo" if cfg.mappo else "torchrl-ippo",
            agent_steps=done_steps,
            resumed_from=resumed_from,
            wall_s=time.monotonic() - started,
            history=history,
            extra={"learner": learner, **({"stages": stage_log} if cfg.curriculum else {})},
        )
    finally:
        if writer is not None:
            writer.close()
        if collector is not None:
            collector.shutdown()
        if env is not None and not env.is_closed:
            env.close()
        for item in owned:
            item.close()
        ranks.close()
