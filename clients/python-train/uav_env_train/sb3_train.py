"""PPO with parameter sharing on Stable-Baselines3: one policy, every UAV its own VecEnv slot.

`UavVecEnv` runs the arenas in RESPAWN mode, so each of the A·U slots is an endless stream of
one UAV's episodes and the shared policy only ever sees one UAV's own observation (decentralized
execution). The run directory holds:

- ``train_config.json`` (everything needed to resume or reproduce), ``scenario.json`` (the
  resolved scenario), ``final_model.zip`` and, with normalization, ``vecnormalize.pkl``;
- ``checkpoints/model_<steps>_steps.zip`` (+ ``model_vecnormalize_<steps>_steps.pkl``);
- ``tb/`` (TensorBoard) and ``summary.json`` (steps, wall time, the last rollouts' metrics).

``--resume`` loads the newest checkpoint and continues the step count to the same total.
"""

from __future__ import annotations

import io
import pickle
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.vec_env import VecNormalize
from uav_env.sb3 import UavVecEnv

from .callbacks import EpisodeMetricsCallback, UpdateCheckpoint
from .curriculum import RunProgress, Stage, stages
from .distributed import resolve_device
from .families import check_family, saved_algorithm, sb3_algorithm, sb3_policy_kwargs
from .mixture import ScenarioMix, split_arenas
from .presets import activation_class
from .run import (
    CHECKPOINTS,
    RunConfig,
    checkpoint_steps,
    latest_checkpoint,
    save_atomically,
    write_summary,
)
from .scenario import SCENARIO_FILE, save_resolved
from .wrappers import EpisodeInfo, SyncedArenas

#: File names inside a run directory.
FINAL_MODEL = "final_model.zip"
VECNORMALIZE = "vecnormalize.pkl"


class LinearSchedule:
    """Learning rate decaying linearly to 0 over the run (picklable, unlike a closure)."""

    def __init__(self, initial: float) -> None:
        self.initial = initial

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * progress_remaining


def make_envs(cfg: RunConfig, stage: Stage | None = None, index: int = 0) -> list[UavVecEnv]:
    """One VecEnv of A·U slots (RESPAWN) per scenario of `stage` (default: all of `cfg`'s,
    its scenario then its ``--mix``), the arenas split among them, each spread over every
    server given; scenario k of stage `index` starts at seed ``seed + index · arenas +
    (arenas before it)``, so no two arenas of a run share a layout stream."""
    every = cfg.scenarios()
    scenarios = [every[k] for k in stage.scenarios] if stage else every
    envs: list[UavVecEnv] = []
    first = index * cfg.arenas
    try:
        for scenario, arenas in zip(
            scenarios, split_arenas(cfg.arenas, len(scenarios)), strict=True
        ):
            envs.append(
                UavVecEnv(
                    cfg.address(),
                    num_arenas=arenas,
                    seed=cfg.seed + first,
                    stream=cfg.stream,
                    failover=cfg.failover,
                    **scenario.client_kwargs(),
                )
            )
            first += arenas
    except BaseException:
        for env in envs:
            env.close()
        raise
    return envs


def _training_env(cfg: RunConfig, raws: list[UavVecEnv], names: list[str]):
    """The scenarios' VecEnvs, each with arena restarts when asked for, as one VecEnv."""
    synced = [SyncedArenas(raw, cfg.seed) if cfg.hparams["sync_arenas"] else raw for raw in raws]
    if len(synced) == 1:
        return EpisodeInfo(synced[0])
    return EpisodeInfo(ScenarioMix(synced, names))


def _open_stage(cfg: RunConfig, stage: Stage, index: int):
    """The training VecEnv of `stage` (stage `index` of the run) and its observation layout;
    saves the resolved scenario of each of its scenarios (``scenario.json``,
    ``scenario_mix<k>.json``)."""
    every = cfg.scenarios()
    raws = make_envs(cfg, stage, index)
    try:
        layout = raws[0].client.layout
        check_family(cfg.policy, framework="sb3", independent=False, history=layout.history_frames)
        env = _training_env(cfg, raws, [every[k].describe() for k in stage.scenarios])
        for k, raw in zip(stage.scenarios, raws, strict=True):
            name = f"scenario_mix{k}.json" if k else SCENARIO_FILE
            save_resolved(raw.client.spec.scenario_json, cfg.out, name=name)
    except BaseException:
        for raw in raws:
            raw.close()
        raise
    return env, layout


def _normalized(env, h: dict[str, Any], carried: VecNormalize | None, stats: Path | None):
    """`env` under VecNormalize, its statistics carried from the last stage's env, else loaded
    from `stats` when it exists, else fresh."""
    if carried is not None:
        # VecNormalize pickles without its venv (what `VecNormalize.load` reads back).
        norm = pickle.loads(pickle.dumps(carried))
        norm.set_venv(env)
    elif stats is not None and stats.exists():
        norm = VecNormalize.load(str(stats), env)
    else:
        return VecNormalize(
            env, norm_obs=h["normalize_obs"], norm_reward=h["normalize_reward"], gamma=h["gamma"]
        )
    norm.training = True
    return norm


def _ppo_kwargs(h: dict[str, Any], num_envs: int, policy: str, layout) -> dict[str, Any]:
    lr = h["learning_rate"]
    rollout = h["n_steps"] * num_envs
    batch = min(h["batch_size"], rollout)
    return {
        "n_steps": h["n_steps"],
        "batch_size": batch,
        "learning_rate": LinearSchedule(lr) if h["lr_schedule"] == "linear" else lr,
        "n_epochs": h["n_epochs"],
        "gamma": h["gamma"],
        "gae_lambda": h["gae_lambda"],
        "clip_range": h["clip_range"],
        "ent_coef": h["ent_coef"],
        "vf_coef": h["vf_coef"],
        "max_grad_norm": h["max_grad_norm"],
        "target_kl": h["target_kl"],
        "policy_kwargs": {
            "net_arch": {"pi": list(h["net_arch"]), "vf": list(h["net_arch"])},
            "activation_fn": activation_class(h["activation"]),
            "log_std_init": h["log_std_init"],
            **sb3_policy_kwargs(policy, h, layout),
        },
    }


def _resume_stats(out: Path, resume_from: tuple[Path, int] | None) -> Path | None:
    """The normalization statistics saved with the model `train` resumes from."""
    if resume_from is None:
        return None
    path, steps = resume_from
    if steps < 0:
        return out / VECNORMALIZE
    return path.with_name(f"model_vecnormalize_{steps}_steps.pkl")


def _steps_done(resume_from: tuple[Path, int] | None) -> int:
    """Agent steps the model `train` resumes from has taken: a checkpoint's name says; a
    finished run's final model is read."""
    if resume_from is None:
        return 0
    path, steps = resume_from
    if steps >= 0:
        return steps
    return saved_algorithm(path).load(str(path), device="cpu").num_timesteps


def _model(cfg: RunConfig, env, source, layout):
    """A new PPO (RecurrentPPO for a recurrent family) on `env`, or the one saved at `source`
    (a path or bytes) continued on it."""
    kwargs = _ppo_kwargs(cfg.hparams, env.num_envs, cfg.policy, layout)
    algorithm, policy = sb3_algorithm(cfg.policy)
    if source is None:
        return algorithm(
            policy,
            env,
            seed=cfg.seed,
            device=sb3_device(cfg.device),
            tensorboard_log=str(cfg.out / "tb"),
            verbose=cfg.verbose,
            **kwargs,
        )
    return algorithm.load(
        source,
        env=env,
        device=sb3_device(cfg.device),
        tensorboard_log=str(cfg.out / "tb"),
        custom_objects={"n_steps": kwargs["n_steps"], "batch_size": kwargs["batch_size"]},
    )


def train(cfg: RunConfig) -> dict[str, Any]:
    """Trains (or resumes) the run `cfg` describes, stage by stage with ``--curriculum``;
    returns the summary written to disk."""
    out = cfg.out
    h = cfg.hparams
    resume_from = latest_checkpoint(out, ".zip") if cfg.resume else None
    if cfg.resume and resume_from is None and not (out / FINAL_MODEL).exists():
        raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'}")
    if resume_from is None and cfg.resume:
        resume_from = (out / FINAL_MODEL, -1)  # finished run: continue from its final model
    started = time.monotonic()
    every = cfg.scenarios()
    plan = stages(len(every), cfg.timesteps, cfg.curriculum)
    first = 0
    if len(plan) > 1:  # a resumed run picks up in the stage its model's step count is in
        done = _steps_done(resume_from)
        first = next((k for k, s in enumerate(plan) if s.end > done), len(plan) - 1)
    normalize = h["normalize_obs"] or h["normalize_reward"]
    metrics = EpisodeMetricsCallback()
    callbacks: list = [metrics]
    if cfg.checkpoint_every > 0:
        callbacks.append(UpdateCheckpoint(cfg.checkpoint_every, str(out / CHECKPOINTS), normalize))
    env, model, already, log = None, None, None, []
    try:
        cfg.save()
        for index in range(first, len(plan)):
            stage = plan[index]
            previous, source = env, str(resume_from[0]) if resume_from else None
            if model is not None:
                source = io.BytesIO()
                model.save(source)
                source.seek(0)
            env, layout = _open_stage(cfg, stage, index)
            if normalize:
                carried = previous if isinstance(previous, VecNormalize) else None
                env = _normalized(env, h, carried, _resume_stats(out, resume_from))
            if previous is not None:
                previous.close()
            model = _model(cfg, env, source, layout)
            if len(plan) > 1:
                model.lr_schedule = RunProgress(model.lr_schedule, stage.end, cfg.timesteps)
            if already is None:
                already = model.num_timesteps
            begin = model.num_timesteps
            remaining = max(stage.end - begin, 0)
            if remaining > 0:
                model.learn(
                    total_timesteps=remaining,
                    callback=callbacks,
                    progress_bar=cfg.progress,
                    tb_log_name="ppo",
                    reset_num_timesteps=source is None,
                )
            names = [every[k].describe() for k in stage.scenarios]
            log.append({"scenarios": names, "start": begin, "end": int(model.num_timesteps)})
        # The statistics first: a final model on disk means a finished run.
        if normalize:
            save_atomically(out / VECNORMALIZE, env.save)
        save_atomically(out / FINAL_MODEL, model.save)
        return write_summary(
            cfg,
            framework="sb3",
            agent_steps=int(model.num_timesteps),
            resumed_from=int(already) if resume_from is not None else None,
            wall_s=time.monotonic() - started,
            history=metrics.history,
            extra={"stages": log} if cfg.curriculum else None,
        )
    finally:
        if env is not None:
            env.close()


def load_policy(model_path: Path):
    """(PPO or RecurrentPPO model, VecNormalize stats or None) saved by `train` at
    `model_path`."""
    model = saved_algorithm(model_path).load(str(model_path), device="cpu")
    stats = None
    candidates = [model_path.with_name(VECNORMALIZE)]
    steps = checkpoint_steps(model_path)
    if steps is not None:
        candidates.insert(0, model_path.with_name(f"model_vecnormalize_{steps}_steps.pkl"))
    for path in candidates:
        if path.exists():
            with path.open("rb") as f:
                stats = pickle.load(f)  # a VecNormalize without its venv: normalize_obs works
            break
    return model, stats


def sb3_device(choice: str) -> str:
    """`--device` for SB3: "auto" is the CPU, where SB3 itself advises running PPO with an MLP
    policy (small networks gain nothing from a GPU); "cuda" puts it on the GPU anyway."""
    if choice == "cuda":
        return str(resolve_device("cuda"))
    return "cpu"


def summary_line(summary: dict[str, Any]) -> str:
    """One line for the console."""
    last = summary.get("final_metrics") or {}
    return (
        f"trained {summary['agent_steps']} agent steps in {summary['wall_s']:.0f} s; last "
        f"rollouts: success {last.get('success_rate', float('nan')):.3f}, collisions/UAV-episode "
        f"{last.get('collisions_per_episode', float('nan')):.3f} -> {summary['out']}"
    )


__all__ = ["FINAL_MODEL", "VECNORMALIZE", "load_policy", "train"]
