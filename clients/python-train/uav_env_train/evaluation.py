"""Evaluation: whole arena episodes on fixed seeds, statistics with 95% intervals, the table.

Every controller flies the same episodes: arenas run in WAIT mode with autoreset DISABLED, and
evaluation episode k is an arena reset with seed ``seed + k`` (a reset seed fixes the layout,
the obstacles and the LiDAR noise stream), whichever arena runs it and whenever it starts. An
episode ends when every UAV of its arena has reached its target, collided or hit the step
limit.

Statistics (n = evaluation episodes; UAV episodes are U per evaluation episode):

- success: share of UAV episodes that reached their target, Wilson score interval;
- all reached: share of evaluation episodes in which every UAV reached its target, Wilson;
- collisions/episode: collision steps per evaluation episode, summed over its UAVs (a collision
  ends a UAV's episode in every preset, so at most U), mean ± t·s/√n; when none occurred, the
  one-sided "rule of three" bound [0, 3/n];
- path efficiency, time to goal (s) and energy (Σ‖v‖²dt, m²/s): means over UAV episodes that
  reached their target, mean ± t·s/√n;
- min separation (m): the closest approach of two UAVs per evaluation episode, mean ± t·s/√n.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from uav_env.vector import VectorClient

from .baselines import Controller, PotentialFieldController, StraightController
from .orca import OrcaController
from .run import HelpFormatter, json_safe
from .scenario import SCENARIO_FILE, Scenario, load_resolved, parse_scenario

#: Base seed of evaluation episodes (episode k: seed + k), away from training's small seeds.
DEFAULT_EVAL_SEED = 1_000_000
BASELINES = ("straight", "apf", "orca")
SWEEP_NOISE = (0.0, 0.05, 0.1, 0.2)
SWEEP_DROPOUT = (0.0, 0.1, 0.2)
Z95 = 1.959963984540054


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
    started = time.monotonic()
    try:
        controller.bind(client)
        a_count = client.num_arenas
        assigned = list(range(a_count))
        next_episode = a_count
        obs, active = client.reset(seeds=[seed + k for k in assigned])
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
                obs, active = client.reset(
                    mask=mask, seeds={int(a): seed + assigned[a] for a in finished}
                )
            else:
                obs, active = r.obs, r.active
    finally:
        if own:
            client.close()
        close = getattr(controller, "close", None)
        if close is not None:
            close()
    ordered = [done[k] for k in sorted(done)]
    return EvalResult(controller.name, ordered, time.monotonic() - started, recording)


# -- statistics ------------------------------------------------------------------------------------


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
    """Share with its Wilson score interval."""
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    p = successes / n
    z2 = Z95 * Z95
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return Estimate(p, max(0.0, centre - half), min(1.0, centre + half), n)


def _t95(dof: int) -> float:
    """The 97.5% quantile of Student's t with `dof` degrees of freedom (two-sided 95%).

    Exact for 1 and 2 degrees of freedom; above, the Cornish-Fisher expansion in 1/dof to the
    fourth order (within 4e-3 of the exact value at 3, 1e-3 from 4 on, tending to the normal
    quantile), so no scipy is needed.
    """
    if dof < 1:
        return math.inf
    if dof == 1:
        return math.tan(math.pi * 0.475)
    if dof == 2:
        return 0.95 * math.sqrt(2.0 / (4 * 0.975 * 0.025))
    z = Z95
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / dof + g2 / dof**2 + g3 / dof**3 + g4 / dof**4


def mean_interval(values: Sequence[float], *, counts: bool = False) -> Estimate:
    """Mean ± t·s/√n; for non-negative counts that are all zero, the rule-of-three bound."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    mean = float(v.mean())
    if counts and not v.any():
        return Estimate(0.0, 0.0, 3.0 / n, n)
    if n == 1:
        return Estimate(mean, math.nan, math.nan, 1)
    half = _t95(n - 1) * float(v.std(ddof=1)) / math.sqrt(n)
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
    """Rows of (policy, statistics) as aligned text, or a Markdown table."""
    header = ["policy", *(c[0] for c in COLUMNS.values())]
    body = [
        [name, *(stats[k].format(d, s) for k, (_, d, s) in COLUMNS.items())] for name, stats in rows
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


# -- the command -----------------------------------------------------------------------------------


def make_baseline(name: str, *, noise: float = 0.0, seed: int = 0) -> Controller:
    """A baseline by name; ORCA perceives positions with Gaussian noise `noise` (metres)."""
    if name == "straight":
        return StraightController()
    if name == "apf":
        return PotentialFieldController()
    if name == "orca":
        return OrcaController(perception_noise=noise, seed=seed)
    raise ValueError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")


def eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-env-eval",
        description="Evaluate a trained policy (and/or baselines) on fixed-seed arena episodes "
        "and print a table with 95% confidence intervals.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--model", type=Path, default=None, help="final_model.zip (SB3) or .pt")
    p.add_argument("--episodes", type=int, default=100, help="arena episodes per policy")
    p.add_argument(
        "--scenario",
        default=None,
        help="preset, .json/.toml file or JSON text (default: the model's scenario.json, "
        "else paper-crossing)",
    )
    p.add_argument("--server", action="append", default=None, metavar="HOST:PORT")
    p.add_argument("--arenas", type=int, default=16, help="arenas stepped together")
    p.add_argument("--seed", type=int, default=DEFAULT_EVAL_SEED, help="episode k uses seed + k")
    p.add_argument(
        "--baselines",
        nargs="?",
        const=",".join(BASELINES),
        default=None,
        help=f"comma-separated baselines to add (bare flag: {','.join(BASELINES)})",
    )
    p.add_argument("--noise", type=float, default=None, help="LiDAR noise σ in metres")
    p.add_argument("--dropout", type=float, default=None, help="LiDAR ray dropout probability")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="directory for trajectories.png, episode.gif, sweep.png and eval.json/.md "
        "(default: <model dir>/eval with a model)",
    )
    p.add_argument("--no-plot", action="store_true", help="write no files")
    p.add_argument(
        "--sweep",
        action="store_true",
        help="robustness sweep over LiDAR noise σ ∈ {0, 0.05, 0.1, 0.2} × dropout ∈ "
        "{0, 0.1, 0.2} (ORCA gets position noise σ instead)",
    )
    p.add_argument("--sweep-episodes", type=int, default=None, help="default: --episodes")
    return p


def _scenario_for(args: argparse.Namespace) -> Scenario:
    if args.scenario is not None:
        return parse_scenario(args.scenario)
    if args.model is not None and (args.model.parent / SCENARIO_FILE).exists():
        return load_resolved(args.model.parent / SCENARIO_FILE)
    return parse_scenario(None)


def _lidar(noise: float | None, dropout: float | None) -> dict[str, Any]:
    lidar = {}
    if noise is not None:
        lidar["noise_std"] = noise
    if dropout is not None:
        lidar["dropout"] = dropout
    return {"lidar": lidar} if lidar else {}


def eval_cli(argv: Sequence[str] | None = None) -> int:
    from .policies import load_controller

    args = eval_parser().parse_args(argv)
    if args.model is None and not args.baselines:
        raise SystemExit("uav-env-eval: give --model PATH and/or --baselines")
    scenario = _scenario_for(args).with_overrides(_lidar(args.noise, args.dropout))
    names = [b.strip() for b in (args.baselines or "").split(",") if b.strip()]
    factories: list[Callable[[float], Controller]] = []
    if args.model is not None:
        controller = load_controller(args.model)
        factories.append(lambda _noise, c=controller: c)
    for name in names:
        make_baseline(name)  # fail early on a bad name
        factories.append(lambda noise, n=name: make_baseline(n, noise=noise, seed=args.seed))
    plot_dir = None
    if not args.no_plot:
        plot_dir = args.plot or (args.model.parent / "eval" if args.model is not None else None)
    address = list(args.server) if args.server else None

    print(
        f"uav-env-eval: {args.episodes} arena episodes per policy on {scenario.describe()}, "
        f"seeds {args.seed}..{args.seed + args.episodes - 1}",
        file=sys.stderr,
    )
    results: list[EvalResult] = []
    noise = args.noise or 0.0
    for make in factories:
        controller = make(noise)
        result = run_episodes(
            controller,
            address=address,
            scenario=scenario,
            episodes=args.episodes,
            arenas=args.arenas,
            seed=args.seed,
            record=plot_dir is not None,
        )
        print(f"  {result.name}: {result.wall_s:.1f} s", file=sys.stderr)
        results.append(result)
    rows = [(r.name, statistics(r)) for r in results]
    print(format_table(rows))
    print(format_failures(results))
    report: dict[str, Any] = {
        "scenario": {"preset": scenario.preset, "overrides": scenario.overrides},
        "episodes": args.episodes,
        "seed": args.seed,
        "model": str(args.model) if args.model else None,
        "results": {name: {k: e.to_dict() for k, e in s.items()} for name, s in rows},
        "failures": {r.name: failures(r) for r in results},
    }
    if args.sweep:
        report["sweep"] = run_sweep(
            factories,
            address=address,
            scenario=scenario,
            episodes=args.sweep_episodes or args.episodes,
            arenas=args.arenas,
            seed=args.seed,
        )
    if plot_dir is not None:
        from . import plots

        plot_dir.mkdir(parents=True, exist_ok=True)
        written = [
            plots.trajectories(results, plot_dir / "trajectories.png"),
            plots.animation(results[0], plot_dir / "episode.gif"),
        ]
        if args.sweep:
            written.append(plots.sweep(report["sweep"], plot_dir / "sweep.png"))
        (plot_dir / "eval.md").write_text(format_table(rows, markdown=True) + "\n")
        (plot_dir / "eval.json").write_text(json.dumps(json_safe(report), indent=2) + "\n")
        written += [plot_dir / "eval.md", plot_dir / "eval.json"]
        print("wrote " + ", ".join(str(p) for p in written if p is not None), file=sys.stderr)
    return 0


def run_sweep(
    factories: list[Callable[[float], Controller]],
    *,
    address: Any,
    scenario: Scenario,
    episodes: int,
    arenas: int,
    seed: int,
) -> list[dict[str, Any]]:
    """Every controller at every (noise, dropout) of the sweep grid; rows for `plots.sweep`."""
    rows = []
    for dropout in SWEEP_DROPOUT:
        for noise in SWEEP_NOISE:
            varied = scenario.with_overrides(_lidar(noise, dropout))
            for make in factories:
                result = run_episodes(
                    make(noise),
                    address=address,
                    scenario=varied,
                    episodes=episodes,
                    arenas=arenas,
                    seed=seed,
                )
                stats = statistics(result)
                rows.append(
                    {
                        "policy": result.name,
                        "noise_std": noise,
                        "dropout": dropout,
                        **{k: e.to_dict() for k, e in stats.items()},
                    }
                )
                print(
                    f"  sweep σ={noise:.2f} dropout={dropout:.1f} {result.name:<10} "
                    f"success {stats['success'].format(1, 100)}  "
                    f"collisions/ep {stats['collisions'].format(3)}",
                    file=sys.stderr,
                )
    return rows
