"""Console scripts ``uav-env-train``, ``uav-env-eval``, ``uav-env-export`` and ``uav-env-bench``
(argument parsing only)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from .curriculum import stage_scenarios, stages
from .distributed import (
    Ranks,
    default_threads,
    launched_by_torchrun,
    shard_arenas,
    usable_cpus,
)
from .families import FAMILIES, check_family
from .launch import run_torchrun, torchrun_command
from .presets import PRESETS, get_preset
from .run import TRAIN_CONFIG, HelpFormatter, RunConfig
from .scenario import parse_json_object, parse_scenario


def _threads(cfg: RunConfig, local_ranks: int) -> int:
    """Sets torch's thread count (the one given, else the CPUs shared among local ranks)."""
    import torch

    n = cfg.threads if cfg.threads else default_threads(local_ranks)
    torch.set_num_threads(n)
    return n


def train_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-env-train",
        description="Train one PPO policy shared by every UAV (decentralized execution) "
        "against uav-env servers.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--preset",
        default="fast",
        choices=sorted(PRESETS),
        help="; ".join(f"{k}: {v.description}" for k, v in PRESETS.items()),
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="scenario preset name, a .json/.toml config file, or JSON text "
        "(default: the training preset's, paper-crossing for all but explore)",
    )
    p.add_argument(
        "--override",
        default=None,
        help='JSON object merged onto the scenario, e.g. \'{"lidar": {"noise_std": 0.1}}\'',
    )
    p.add_argument(
        "--mix",
        action="append",
        default=[],
        metavar="SCENARIO",
        help="also train on this scenario (as --scenario takes it; repeatable), one shared "
        "policy over all at once with the arenas split evenly; the preset's patch and "
        "--override apply to each. torchrl: one scenario per rank (--nproc-per-node a "
        "multiple of the scenarios; the same UAVs per arena)",
    )
    p.add_argument(
        "--curriculum",
        action="store_true",
        help="with --mix: train the scenarios in stages instead of all at once, equal "
        "shares of --timesteps; stage k trains on --scenario and the first k --mix at once "
        "(e.g. 4 -> 4+8 -> 4+8+16 UAVs). torchrl: each stage's scenarios split over the "
        "ranks (--nproc-per-node a multiple of every stage's scenario count)",
    )
    p.add_argument(
        "--hparams", default=None, help="JSON object overriding hyperparameters of the preset"
    )
    p.add_argument(
        "--policy",
        default=None,
        metavar="FAMILY",
        help=f"policy family, of {', '.join(FAMILIES)} (default: the preset's; mlp but for "
        "fast-conv1d): mlp over the whole observation; "
        "conv1d: Long et al.'s Conv1D encoder over the last K LiDAR scans (needs --frames); "
        "lstm: sb3-contrib RecurrentPPO (a state per UAV, reset at its episode start). "
        "Sizes through --hparams (conv_filters, conv_kernels, conv_strides, conv_fc, "
        "lstm_hidden, lstm_layers)",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=None,
        metavar="K",
        help="observe the last K frames, newest first (sets the scenario's "
        "observation.history; conv1d convolves their scans)",
    )
    p.add_argument(
        "--range-rate",
        action="store_true",
        help="add each LiDAR ray's range rate from the UAV's own last two scans (sets the "
        "scenario's observation.range_rate; conv1d convolves it beside the scans)",
    )
    p.add_argument(
        "--server",
        action="append",
        default=None,
        metavar="HOST:PORT",
        help="a uav-env server (repeatable; arenas are spread over all). None: start one here",
    )
    p.add_argument("--arenas", type=int, default=None, help="arenas (default: the preset's)")
    p.add_argument("--seed", type=int, default=None, help="seed (default 0)")
    p.add_argument("--timesteps", type=int, default=None, help="agent steps (default: preset's)")
    p.add_argument("--out", type=Path, default=None, help="run directory (default runs/<...>)")
    p.add_argument(
        "--checkpoint-every", type=int, default=None, help="agent steps between checkpoints"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (same settings, same total)",
    )
    p.add_argument("--framework", choices=["sb3", "torchrl"], default=None)
    p.add_argument("--mappo", action="store_true", help="torchrl: centralized critic (MAPPO)")
    p.add_argument(
        "--critic",
        choices=["obs", "state"],
        default=None,
        help="--mappo: what the critic reads: every UAV's observation of the arena (obs, the "
        "default) or the server's global state of the arena with the UAV's own observation "
        "(state; turns on the scenario's observation.global_state). The actor reads only its "
        "own observation either way",
    )
    p.add_argument(
        "--independent",
        action="store_true",
        help="sb3: one PPO learner per UAV index, each in its own process, all driving the "
        "same arenas through agent views (the paper's set-up), instead of one shared policy",
    )
    p.add_argument(
        "--on-missing",
        choices=["fail", "hover"],
        default="fail",
        help="--independent: when a learner vanishes, the others stop with an error (fail) or "
        "go on with its UAV hovering (hover)",
    )
    p.add_argument("--stream", action="store_true", help="step over StepStream")
    p.add_argument(
        "--failover",
        action="store_true",
        help="with several servers: when one is lost, recreate its arenas on the others and go "
        "on (their running episodes count as truncated)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads per process (default: the CPUs here shared evenly among the ranks "
        "on this machine)",
    )
    p.add_argument(
        "--device",
        choices=["auto", "cpu", "cuda"],
        default=None,
        help="where inference and the PPO update run; auto (the default): torchrl on a GPU when "
        "torch sees one, sb3 on the CPU (as SB3 advises for MLP policies)",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="torchrl: this process is one rank of a data-parallel run that torchrun started "
        "(DD-PPO: each rank its own arenas and servers, gradients and statistics averaged "
        "over all ranks)",
    )
    p.add_argument(
        "--nproc-per-node",
        type=int,
        default=None,
        metavar="N",
        help="torchrl: run N data-parallel ranks on this machine: starts torchrun with this "
        "command and --distributed in every rank (standalone, or with --nnodes)",
    )
    p.add_argument(
        "--nnodes",
        type=int,
        default=1,
        metavar="M",
        help="with --nproc-per-node: machines in the run; start the same command on each",
    )
    p.add_argument(
        "--rdzv-endpoint",
        default=None,
        metavar="HOST:PORT",
        help="with --nnodes: where the machines meet (c10d rendezvous hosted by HOST, e.g. "
        "the first machine, port 29400)",
    )
    p.add_argument(
        "--rdzv-timeout",
        type=float,
        default=None,
        metavar="S",
        help="with --nnodes: seconds to wait for every machine (default torchrun's, 600)",
    )
    p.add_argument(
        "--max-restarts",
        type=int,
        default=0,
        metavar="K",
        help="with --nproc-per-node: restart the ranks up to K times after a failure; they "
        "resume from the last checkpoint (set --checkpoint-every)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


def _run_config(args: argparse.Namespace) -> RunConfig:
    if args.resume:
        if args.out is None:
            raise SystemExit("--resume needs --out DIR")
        if (args.out / TRAIN_CONFIG).exists():
            cfg = RunConfig.load(args.out)
            cfg.out = args.out
            for name in ("timesteps", "arenas", "checkpoint_every", "threads", "seed", "device"):
                value = getattr(args, name)
                if value is not None:
                    setattr(cfg, name, value)
            cfg.distributed = args.distributed
            if args.server:
                cfg.servers = list(args.server)
            cfg.failover = cfg.failover or args.failover
            cfg.resume, cfg.progress, cfg.verbose = True, not args.no_progress, args.verbose
            return cfg
    preset = get_preset(args.preset)
    frames = {}
    if args.frames is not None:
        if args.frames < 1:
            raise SystemExit(f"uav-env-train: --frames must be at least 1, got {args.frames}")
        frames = {"observation": {"history": args.frames}}
    if args.range_rate:
        frames = {"observation": {**frames.get("observation", {}), "range_rate": True}}
    patches = (
        preset.scenario_overrides,
        parse_json_object(args.override, "--override"),
        frames,
    )
    scenario = parse_scenario(args.scenario or preset.scenario).with_overrides(*patches)
    mix = [parse_scenario(m).with_overrides(*patches) for m in args.mix]
    framework = args.framework or "sb3"
    name = scenario.preset or "custom"
    kind = f"{framework}-independent" if args.independent else framework
    return RunConfig(
        out=args.out or Path("runs") / f"{kind}-{args.preset}-{name}",
        preset=preset.name,
        framework=framework,
        scenario=scenario,
        mix=mix,
        curriculum=args.curriculum,
        hparams=preset.resolved_hparams(parse_json_object(args.hparams, "--hparams")),
        policy=args.policy or preset.policy,
        timesteps=args.timesteps or preset.timesteps,
        arenas=args.arenas or preset.arenas,
        seed=args.seed or 0,
        servers=list(args.server or []),
        checkpoint_every=args.checkpoint_every or 0,
        mappo=args.mappo,
        critic=args.critic or "obs",
        stream=args.stream,
        failover=args.failover,
        independent=args.independent,
        on_missing=args.on_missing,
        threads=args.threads,
        device=args.device or "auto",
        distributed=args.distributed,
        resume=args.resume,
        progress=not args.no_progress,
        verbose=args.verbose,
    )


def _check_launch(args: argparse.Namespace, cfg: RunConfig) -> None:
    """Refuses combinations that cannot run, before anything is written."""
    try:
        check_family(
            cfg.policy,
            framework=cfg.framework,
            independent=cfg.independent,
            history=min(s.history() for s in cfg.scenarios()),
        )
    except ValueError as e:
        raise SystemExit(f"uav-env-train: {e}") from None
    torchrl_only = [
        flag
        for flag, given in (
            ("--distributed", cfg.distributed),
            ("--nproc-per-node", args.nproc_per_node is not None),
        )
        if given
    ]
    if torchrl_only and (cfg.framework != "torchrl" or cfg.independent):
        kind = "--independent (sb3)" if cfg.independent else f"--framework {cfg.framework}"
        raise SystemExit(
            f"uav-env-train: {', '.join(torchrl_only)} needs --framework torchrl, not {kind} "
            "(SB3 has no data-parallel learner)"
        )
    if args.critic is not None and not (cfg.mappo and cfg.framework == "torchrl"):
        raise SystemExit(
            f"uav-env-train: --critic {args.critic} chooses MAPPO's critic: it needs "
            "--framework torchrl --mappo"
        )
    if cfg.independent and cfg.framework != "sb3":
        raise SystemExit("uav-env-train: --independent trains with sb3")
    if cfg.mix and cfg.independent:
        raise SystemExit("uav-env-train: --mix trains one shared policy, not --independent ones")
    if cfg.mix and cfg.framework == "torchrl":
        scenarios = len(cfg.scenarios())
        if args.nproc_per_node is None and not cfg.distributed:
            raise SystemExit(
                f"uav-env-train: --mix with --framework torchrl trains one scenario per rank: "
                f"give --nproc-per-node N, N a multiple of the {scenarios} scenarios"
            )
        if args.nproc_per_node is not None:
            try:  # every rank would refuse it; say so once, before starting any
                plan = stages(scenarios, cfg.timesteps, cfg.curriculum)
                stage_scenarios(plan, args.nproc_per_node * args.nnodes, 0)
            except ValueError as e:
                raise SystemExit(f"uav-env-train: {e}") from None
    if cfg.curriculum and not cfg.mix:
        raise SystemExit("uav-env-train: --curriculum stages the --mix scenarios; give --mix")
    if cfg.distributed and not launched_by_torchrun():
        raise SystemExit(
            "uav-env-train: --distributed runs as one rank of a torchrun group; start it with "
            "`torchrun --nproc-per-node N -m uav_env_train.cli ... --distributed` or use "
            "`uav-env-train --nproc-per-node N ...`"
        )
    if args.nproc_per_node is not None and args.nproc_per_node < 1:
        raise SystemExit("uav-env-train: --nproc-per-node must be at least 1")
    launch_only = [
        flag
        for flag, given in (
            ("--nnodes", args.nnodes != 1),
            ("--rdzv-endpoint", args.rdzv_endpoint is not None),
            ("--rdzv-timeout", args.rdzv_timeout is not None),
            ("--max-restarts", args.max_restarts != 0),
        )
        if given
    ]
    if launch_only and args.nproc_per_node is None:
        raise SystemExit(
            f"uav-env-train: {', '.join(launch_only)} go with --nproc-per-node (or pass them "
            "to torchrun itself)"
        )
    if args.nnodes < 1 or args.max_restarts < 0:
        raise SystemExit("uav-env-train: --nnodes must be at least 1, --max-restarts at least 0")
    if args.nnodes > 1 and not args.rdzv_endpoint:
        raise SystemExit("uav-env-train: --nnodes > 1 needs --rdzv-endpoint HOST:PORT")
    if args.nproc_per_node is not None:
        try:  # the ranks would each refuse it; say so once, before starting any
            shard_arenas(cfg.arenas, args.nproc_per_node * args.nnodes, 0)
        except ValueError as e:
            raise SystemExit(f"uav-env-train: {e}") from None


def train_main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = train_parser().parse_args(argv)
    cfg = _run_config(args)
    _check_launch(args, cfg)
    if args.nproc_per_node is not None:
        cmd = torchrun_command(
            argv,
            args.nproc_per_node,
            nnodes=args.nnodes,
            endpoint=args.rdzv_endpoint,
            timeout_s=args.rdzv_timeout,
            max_restarts=args.max_restarts,
        )
        return run_torchrun(cmd, args.nnodes, args.rdzv_endpoint)
    ranks = Ranks.from_env() if cfg.distributed else Ranks()
    threads = _threads(cfg, ranks.local_world)
    if ranks.main:
        layout = f"{ranks.world} rank{'s' if ranks.world > 1 else ''}"
        scenarios = " and ".join(s.describe() for s in cfg.scenarios())
        if ranks.distributed:
            layout += f" ({ranks.local_world} on this machine)"
        print(
            f"uav-env-train: {cfg.framework}{' MAPPO' if cfg.mappo else ''} preset {cfg.preset}, "
            f"scenario {scenarios}, {cfg.arenas} arenas, {cfg.timesteps} agent "
            f"steps, {layout} x {threads} torch thread{'s' if threads > 1 else ''} "
            f"({usable_cpus()} CPUs) -> {cfg.out}",
            file=sys.stderr,
        )
    if cfg.independent:
        from .independent import train
    elif cfg.framework == "torchrl":
        from .torchrl_train import train
    else:
        from .sb3_train import train
    from .sb3_train import summary_line

    summary = train(cfg)
    if ranks.main:
        print(summary_line(summary))
    return 0


def eval_main(argv: Sequence[str] | None = None) -> int:
    from .evaluation import eval_cli

    return eval_cli(argv)


def export_main(argv: Sequence[str] | None = None) -> int:
    """``uav-env-export``: a trained policy as ONNX (see `uav_env_train.export`)."""
    from .export import export_cli

    return export_cli(argv)


def bench_main(argv: Sequence[str] | None = None) -> int:
    """``uav-env-bench``: the benchmark suite (see `uav_env_train.bench`)."""
    from .bench import bench_cli

    return bench_cli(argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(train_main())

__all__ = ["eval_main", "export_main", "train_main", "train_parser"]
