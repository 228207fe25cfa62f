"""Independent PPO learners, as in the paper: one per UAV index, each in its own process.

`train` (the ``uav-env-train --independent`` run) creates one session for independent learners
on the first server (RESPAWN, SAME_STEP, a barrier), then starts one learner process per UAV
index (``python -m uav_env_train.independent``). Learner k attaches to UAV slot k, wraps its
`AgentView` as a VecEnv of A slots (one per arena, `uav_env.sb3.AgentVecEnv`) and trains its own
SB3 PPO on its own UAV's observations, with the run's hyperparameters, for timesteps / U of its
agent steps. Every step of the arenas is one barrier round that all learners join.

When a learner dies, the others get DEADLINE_EXCEEDED after the barrier deadline (or, with
``--on-missing hover``, go on with its UAV hovering); the parent then stops the rest and reports
which learner failed. The run directory holds ``uav_<k>/`` per learner (its model,
VecNormalize statistics, TensorBoard logs and summary), and ``independent.json``, which
``uav-env-eval --model RUN/independent.json`` evaluates as one controller.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from uav_env.connection import connect
from uav_env.errors import UavEnvError
from uav_env.server import LocalServer

from .run import CHECKPOINTS, RunConfig, save_atomically, write_summary
from .scenario import save_resolved

#: Manifest of an independent run, in its directory.
MANIFEST = "independent.json"
#: Seconds a round waits for the other learners. Generous: it covers the learners' start-up
#: (importing torch) and the PPO update between rollouts, which each learner runs on its own.
BARRIER_TIMEOUT_S = 300.0


def train(cfg: RunConfig) -> dict[str, Any]:
    """Runs the learners of `cfg` to completion; returns the run summary."""
    started = time.monotonic()
    cfg.out.mkdir(parents=True, exist_ok=True)
    cfg.save()
    server = None if cfg.servers else LocalServer()
    address = cfg.servers[0] if cfg.servers else server.address  # type: ignore[union-attr]
    try:
        with connect(address) as conn:
            from uav_env.agents import create_shared_session

            session, spec = create_shared_session(
                conn,
                preset=cfg.scenario.preset or "",
                overrides=cfg.scenario.overrides,
                num_arenas=cfg.arenas,
                seed=cfg.seed,
                barrier_timeout_s=BARRIER_TIMEOUT_S,
                on_missing=cfg.on_missing,
            )
            save_resolved(spec.scenario_json, cfg.out)
            uavs = int(spec.uavs_per_arena)
            try:
                codes = _run_learners(cfg, address, session, uavs)
            finally:
                conn.close_session(session)
    finally:
        if server is not None:
            server.close()
    failed = [k for k, code in enumerate(codes) if code != 0]
    if failed:
        raise RuntimeError(
            f"learners {failed} failed (exit codes {[codes[k] for k in failed]}); see "
            + ", ".join(str(cfg.out / f"uav_{k}" / "learner.log") for k in failed)
        )
    summaries = [
        json.loads((cfg.out / f"uav_{k}" / "summary.json").read_text()) for k in range(uavs)
    ]
    (cfg.out / MANIFEST).write_text(
        json.dumps({"uavs": uavs, "models": [f"uav_{k}/final_model.zip" for k in range(uavs)]})
        + "\n"
    )
    history = _merge_histories([s["history"] for s in summaries])
    return write_summary(
        cfg,
        framework="sb3-independent",
        agent_steps=sum(int(s["agent_steps"]) for s in summaries),
        wall_s=time.monotonic() - started,
        history=history,
    )


def _run_learners(cfg: RunConfig, address: str, session: str, uavs: int) -> list[int]:
    procs = []
    for k in range(uavs):
        directory = cfg.out / f"uav_{k}"
        directory.mkdir(parents=True, exist_ok=True)
        log = (directory / "learner.log").open("w")
        cmd = [sys.executable, "-m", "uav_env_train.independent", "--run", str(cfg.out)]
        cmd += ["--address", address, "--session", session, "--uav", str(k)]
        procs.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log))
    codes: list[int | None] = [None] * uavs
    try:
        while any(c is None for c in codes):
            for k, (p, _) in enumerate(procs):
                if codes[k] is None:
                    codes[k] = p.poll()
            if any(c not in (None, 0) for c in codes):
                break  # one failed: the others would only wait for it
            time.sleep(0.2)
    finally:
        for k, (p, log) in enumerate(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
            codes[k] = p.wait()
            log.close()
    return [int(c) for c in codes]  # type: ignore[arg-type]


def _merge_histories(histories: list[list[dict[str, float]]]) -> list[dict[str, float]]:
    """Rollout rows averaged over the learners (they roll out in lockstep)."""
    rows = []
    for group in zip(*histories, strict=False):
        keys = set.intersection(*(set(r) for r in group))
        row = {}
        for key in keys:
            values = [r[key] for r in group if r[key] is not None and np.isfinite(r[key])]
            row[key] = float(np.mean(values)) if values else float("nan")
        row["timesteps"] = float(sum(r["timesteps"] for r in group))
        rows.append(row)
    return rows


def learner_main(argv: list[str] | None = None) -> int:
    """One learner process: trains UAV `--uav`'s PPO on its agent view of `--session`."""
    p = argparse.ArgumentParser(prog="python -m uav_env_train.independent")
    p.add_argument("--run", type=Path, required=True, help="run directory (train_config.json)")
    p.add_argument("--address", required=True)
    p.add_argument("--session", required=True)
    p.add_argument("--uav", type=int, required=True)
    args = p.parse_args(argv)
    import torch
    from stable_baselines3.common.vec_env import VecNormalize
    from uav_env.agents import AgentView
    from uav_env.sb3 import AgentVecEnv
    from uav_env.spaces import ObservationLayout

    from .callbacks import EpisodeMetricsCallback, UpdateCheckpoint
    from .families import sb3_algorithm
    from .sb3_train import FINAL_MODEL, VECNORMALIZE, _ppo_kwargs, sb3_device
    from .wrappers import EpisodeInfo

    cfg = RunConfig.load(args.run)
    # One learner process per UAV already fills the machine's cores: one thread each by default.
    torch.set_num_threads(max(cfg.threads or 1, 1))
    out = args.run / f"uav_{args.uav}"
    h = cfg.hparams
    started = time.monotonic()
    with connect(args.address) as conn:
        view = AgentView(conn, args.session, args.uav, barrier_timeout_s=BARRIER_TIMEOUT_S)
        env: Any = EpisodeInfo(AgentVecEnv(view))
        normalize = h["normalize_obs"] or h["normalize_reward"]
        if normalize:
            env = VecNormalize(
                env,
                norm_obs=h["normalize_obs"],
                norm_reward=h["normalize_reward"],
                gamma=h["gamma"],
            )
        try:
            algorithm, policy = sb3_algorithm(cfg.policy)
            model = algorithm(
                policy,
                env,
                seed=cfg.seed + args.uav,
                device=sb3_device(cfg.device),
                tensorboard_log=str(out / "tb"),
                verbose=cfg.verbose,
                **_ppo_kwargs(h, env.num_envs, cfg.policy, ObservationLayout(view.spec)),
            )
            metrics = EpisodeMetricsCallback()
            callbacks: list[Any] = [metrics]
            if cfg.checkpoint_every > 0:
                per_learner = max(cfg.checkpoint_every // view.spec.uavs_per_arena, 1)
                callbacks.append(UpdateCheckpoint(per_learner, str(out / CHECKPOINTS), normalize))
            model.learn(
                total_timesteps=max(cfg.timesteps // view.spec.uavs_per_arena, 1),
                callback=callbacks,
                tb_log_name="ppo",
            )
            # The statistics first: a final model on disk means a finished run.
            if normalize:
                save_atomically(out / VECNORMALIZE, env.save)
            save_atomically(out / FINAL_MODEL, model.save)
        except UavEnvError as e:
            print(f"learner {args.uav}: {e.code.name}: {e.message}", file=sys.stderr)
            return 2
        finally:
            env.close()
    learner_cfg = RunConfig.from_dict({**cfg.to_dict(), "out": str(out)})
    write_summary(
        learner_cfg,
        framework="sb3-independent",
        agent_steps=int(model.num_timesteps),
        wall_s=time.monotonic() - started,
        history=metrics.history,
    )
    return 0


if __name__ == "__main__":
    sys.exit(learner_main())
