"""`uav-env-eval`: a policy and the baselines on the same evaluation episodes (`episodes`),
the table of their statistics (`eval_stats`), the figures (`plots`) and the LiDAR sweep.

With ``--safety shield|monitor`` every policy gets a second row, ``<name>+DAA`` (or
``<name>+DAA(monitor)``), flown on the same episodes with ``{"safety": {"mode": ...}}`` merged
into the scenario: the server's detect-and-avoid layer between the policy and the UAVs. The
plain rows then fly with the layer off, also where the scenario turns it on (a run trained with
the shield in the loop saves a scenario that does): plain and ``+DAA`` always compare without
and with it.

On a scenario that maps, a bare ``--baselines`` also flies the frontier explorer
(`uav_env_train.frontier`, ``frontier``; asked for by name on a scenario that does not map, its
bind refuses with a ValueError), and the table gets the explored and overlap columns.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .baselines import Controller, PotentialFieldController, StraightController
from .episodes import DEFAULT_EVAL_SEED, EvalResult, run_episodes
from .eval_stats import Estimate, failures, format_failures, format_table, mapped, statistics
from .frontier import FrontierController
from .orca import OrcaController
from .run import HelpFormatter, json_safe
from .scenario import SCENARIO_FILE, Scenario, load_resolved, parse_scenario

BASELINES = ("straight", "apf", "orca")
#: Baselines that need a mapping scenario: a bare ``--baselines`` adds them when it maps.
MAPPING_BASELINES = ("frontier",)
SWEEP_NOISE = (0.0, 0.05, 0.1, 0.2)
SWEEP_DROPOUT = (0.0, 0.1, 0.2)
#: LiDAR faults of the sweep, each alone (no noise, no dropout) at its documented defaults.
SWEEP_FAULTS = ("frozen", "blackout", "blind_sector", "stuck")
#: ``--safety`` modes of the server's detect-and-avoid layer.
SAFETY_MODES = ("shield", "monitor")


@dataclass(frozen=True)
class Entry:
    """One row of the table: a controller (made for a perception noise) and the safety mode
    merged into the scenario (None: the scenario as given; "off": the layer off)."""

    make: Callable[[float], Controller]
    safety: str | None = None


def with_safety(scenario: Scenario, mode: str | None) -> Scenario:
    """`scenario` with ``{"safety": {"mode": mode}}`` merged in (unchanged for None)."""
    return scenario.with_overrides({"safety": {"mode": mode}}) if mode else scenario


def row_name(name: str, mode: str | None) -> str:
    """The table's name of a policy flown under safety mode `mode`."""
    if mode in (None, "off"):
        return name
    return f"{name}+DAA" if mode == "shield" else f"{name}+DAA({mode})"


def sweep_conditions() -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(row keys, scenario patch) of every sweep point: the noise × dropout grid, then each
    LiDAR fault alone at its defaults (``lidar.faults.<name>: {}``)."""
    out = [
        ({"noise_std": n, "dropout": d, "fault": None}, _lidar(n, d))
        for d in SWEEP_DROPOUT
        for n in SWEEP_NOISE
    ]
    for fault in SWEEP_FAULTS:
        patch = {"lidar": {"noise_std": 0.0, "dropout": 0.0, "faults": {fault: {}}}}
        out.append(({"noise_std": 0.0, "dropout": 0.0, "fault": fault}, patch))
    return out


def fly(entry: Entry, scenario: Scenario, noise: float, **kwargs: Any) -> EvalResult:
    """`run_episodes` of one entry, its result named as the table names it."""
    controller = entry.make(noise)
    result = run_episodes(controller, scenario=with_safety(scenario, entry.safety), **kwargs)
    return replace(result, name=row_name(result.name, entry.safety))


# -- the command -----------------------------------------------------------------------------------


def make_baseline(name: str, *, noise: float = 0.0, seed: int = 0) -> Controller:
    """A baseline by name (`BASELINES`, `MAPPING_BASELINES`); ORCA perceives positions with
    Gaussian noise `noise` (metres)."""
    if name == "straight":
        return StraightController()
    if name == "apf":
        return PotentialFieldController()
    if name == "orca":
        return OrcaController(perception_noise=noise, seed=seed)
    if name == "frontier":
        return FrontierController()
    known = ", ".join(BASELINES + MAPPING_BASELINES)
    raise ValueError(f"unknown baseline {name!r}; known: {known}")


def eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-env-eval",
        description="Evaluate a trained policy (and/or baselines) on fixed-seed arena episodes "
        "and print a table with 95% confidence intervals.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        help="final_model.zip (SB3), .pt (TorchRL), independent.json or an exported .onnx",
    )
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
        help=f"comma-separated baselines to add, of {','.join(BASELINES + MAPPING_BASELINES)} "
        f"(bare flag: {','.join(BASELINES)}, and {','.join(MAPPING_BASELINES)} when the "
        "scenario maps)",
    )
    p.add_argument(
        "--stochastic",
        action="store_true",
        help="beside the model's deterministic row, a <name>(sampled) row flown with actions "
        "sampled from its distribution (SB3 and TorchRL models); each episode's noise comes "
        "from its own seed, so the same seeds give the same episodes at any --arenas",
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
        "{0, 0.1, 0.2} (ORCA gets position noise σ instead), then each LiDAR fault alone at "
        f"its defaults: {', '.join(SWEEP_FAULTS)}",
    )
    p.add_argument("--sweep-episodes", type=int, default=None, help="default: --episodes")
    p.add_argument(
        "--safety",
        choices=SAFETY_MODES,
        default=None,
        help="beside every policy's row, a <name>+DAA row flown with the server's "
        "detect-and-avoid layer in this mode (scenario section safety.mode), in the sweep too",
    )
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
    if args.stochastic and args.model is None:
        raise SystemExit(
            "uav-env-eval: --stochastic samples a learned policy's actions and the heuristics "
            "(--baselines) have no distribution to sample: give --model"
        )
    scenario = _scenario_for(args).with_overrides(_lidar(args.noise, args.dropout))
    names = [b.strip() for b in (args.baselines or "").split(",") if b.strip()]
    factories: list[Callable[[float], Controller]] = []
    if args.model is not None:
        controller = load_controller(args.model)
        factories.append(lambda _noise, c=controller: c)
        if args.stochastic:
            try:
                sampled = load_controller(
                    args.model, f"{controller.name}(sampled)", stochastic=True
                )
            except ValueError as e:
                raise SystemExit(f"uav-env-eval: {e}") from None
            factories.append(lambda _noise, c=sampled: c)

    def baseline(name: str) -> Callable[[float], Controller]:
        return lambda noise: make_baseline(name, noise=noise, seed=args.seed)

    for name in names:
        make_baseline(name)  # fail early on a bad name
        factories.append(baseline(name))
    modes = ["off", args.safety] if args.safety else [None]
    entries = [Entry(make, mode) for make in factories for mode in modes]
    plot_dir = None
    if not args.no_plot:
        plot_dir = args.plot or (args.model.parent / "eval" if args.model is not None else None)
    address = list(args.server) if args.server else None

    print(
        f"uav-env-eval: {args.episodes} arena episodes per policy on {scenario.describe()}, "
        f"seeds {args.seed}..{args.seed + args.episodes - 1}",
        file=sys.stderr,
    )
    # A bare --baselines adds the mapping baselines once a flown row shows the scenario maps.
    extend = args.baselines == ",".join(BASELINES)
    results: list[EvalResult] = []
    pending = list(entries)
    while pending:
        try:
            result = fly(
                pending.pop(0),
                scenario,
                args.noise or 0.0,
                address=address,
                episodes=args.episodes,
                arenas=args.arenas,
                seed=args.seed,
                record=plot_dir is not None,
            )
        except ValueError as e:  # a controller that cannot fly this scenario says why on bind
            raise SystemExit(f"uav-env-eval: {e}") from None
        print(f"  {result.name}: {result.wall_s:.1f} s", file=sys.stderr)
        results.append(result)
        if extend and mapped(result):
            extend = False
            extra = [Entry(baseline(name), mode) for name in MAPPING_BASELINES for mode in modes]
            entries += extra
            pending += extra
    rows = [(r.name, statistics(r)) for r in results]
    print(format_table(rows))
    print(format_failures(results))
    report: dict[str, Any] = {
        "scenario": {"preset": scenario.preset, "overrides": scenario.overrides},
        "episodes": args.episodes,
        "seed": args.seed,
        "model": str(args.model) if args.model else None,
        "safety": args.safety,
        "stochastic": args.stochastic,
        "results": {name: {k: e.to_dict() for k, e in s.items()} for name, s in rows},
        "failures": {r.name: failures(r) for r in results},
    }
    if args.sweep:
        report["sweep"] = run_sweep(
            entries,
            address=address,
            scenario=scenario,
            episodes=args.sweep_episodes or args.episodes,
            arenas=args.arenas,
            seed=args.seed,
        )
        print(format_sweep(report["sweep"]))
    if plot_dir is not None:
        from . import plots

        plot_dir.mkdir(parents=True, exist_ok=True)
        written = [
            plots.trajectories(results, plot_dir / "trajectories.png"),
            plots.animation(results[0], plot_dir / "episode.gif"),
        ]
        markdown = format_table(rows, markdown=True) + "\n"
        if args.sweep:
            written.append(plots.sweep(report["sweep"], plot_dir / "sweep.png"))
            written.append(plots.faults(report["sweep"], plot_dir / "faults.png"))
            markdown += "\n" + format_sweep(report["sweep"], markdown=True) + "\n"
        (plot_dir / "eval.md").write_text(markdown)
        (plot_dir / "eval.json").write_text(json.dumps(json_safe(report), indent=2) + "\n")
        written += [plot_dir / "eval.md", plot_dir / "eval.json"]
        print("wrote " + ", ".join(str(p) for p in written if p is not None), file=sys.stderr)
    return 0


def condition(row: dict[str, Any]) -> str:
    """A sweep row's LiDAR condition as text: the fault, else σ and dropout."""
    if row.get("fault"):
        return f"{row['fault']} fault"
    return f"σ={row['noise_std']:.2f} dropout={row['dropout']:.1f}"


def run_sweep(
    entries: list[Entry],
    *,
    address: Any,
    scenario: Scenario,
    episodes: int,
    arenas: int,
    seed: int,
) -> list[dict[str, Any]]:
    """Every entry at every sweep point (`sweep_conditions`); rows for `plots.sweep` and
    `plots.faults`."""
    rows = []
    for keys, patch in sweep_conditions():
        varied = scenario.with_overrides(patch)
        for entry in entries:
            result = fly(
                entry,
                varied,
                keys["noise_std"],
                address=address,
                episodes=episodes,
                arenas=arenas,
                seed=seed,
            )
            stats = statistics(result)
            rows.append(
                {"policy": result.name, **keys, **{k: e.to_dict() for k, e in stats.items()}}
            )
            print(
                f"  sweep {condition(keys):<22} {result.name:<16} "
                f"success {stats['success'].format(1, 100)}  "
                f"collisions/ep {stats['collisions'].format(3)}",
                file=sys.stderr,
            )
    return rows


def format_sweep(rows: list[dict[str, Any]], *, markdown: bool = False) -> str:
    """The sweep's rows as `format_table` prints the main table, one row per policy and point."""
    table = [
        (
            f"{r['policy']}, {condition(r)}",
            {k: Estimate(**v) for k, v in r.items() if isinstance(v, dict)},
        )
        for r in rows
    ]
    return format_table(table, markdown=markdown)
