"""``uav-env-bench``: the benchmark suite — presets × policies × training seeds, on the fixed
evaluation episodes of `uav_env_train.episodes`, as one table and one figure. More columns
(``--scenario LABEL=SPEC``) test what training never saw, e.g. more UAVs than trained.

A policy is a heuristic (``straight``, ``apf``, ``orca``, and ``frontier`` when asked for: the
exploration baseline, which needs a mapping scenario) or a learned one given as
``NAME=RUN[,RUN...]``: several runs (one per training seed) form one row, whose figures are the
mean over the runs with their spread (min–max); one run gives its 95% interval. ``--safety
shield`` (or ``monitor``) adds a ``+DAA`` row for every policy, flown with the safety section
merged into each preset.

Every (preset, policy, run) cell is written to ``bench.json`` as soon as it is done and skipped
when the suite is run again with the same episodes and seed, so an interrupted suite resumes. A
learned policy whose observation layout differs from a preset's (e.g. a planar policy on
``city-3d``), or ``frontier`` on a preset that does not map, gets a cell that says so instead of
a number.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .episodes import DEFAULT_EVAL_SEED, run_episodes
from .eval_stats import Estimate, statistics
from .run import HelpFormatter, model_file, save_atomically
from .scenario import Scenario, parse_scenario

PRESETS = ("paper-crossing", "dense-static", "dynamic", "swarm-16", "city-3d", "open")
HEURISTICS = ("straight", "apf", "orca")
#: Heuristics that need a mapping scenario; not in the default policies (a preset that does not
#: map gets a cell that says so).
MAPPING_HEURISTICS = ("frontier",)
#: The statistics of the table (see `uav_env_train.eval_stats.COLUMNS`).
SHOWN = ("success", "collisions", "path_efficiency", "time_to_goal_s")
RESULTS = "bench.json"


@dataclass(frozen=True)
class Policy:
    """One row of the suite: a heuristic (no runs) or a learned policy (one run per seed)."""

    name: str
    runs: tuple[Path, ...] = ()
    safety: str | None = None

    @property
    def label(self) -> str:
        """The row's name, as `uav-env-eval --safety` names its rows."""
        if not self.safety:
            return self.name
        return f"{self.name}+DAA" + ("" if self.safety == "shield" else f"({self.safety})")

    def cells(self) -> list[str]:
        """One cell key per run (a heuristic has one)."""
        return [str(r) for r in self.runs] or [self.name]


def parse_policy(text: str) -> Policy:
    """``straight``/``apf``/``orca``/``frontier``, or ``NAME=RUN[,RUN...]`` (a run directory or
    model file; without ``NAME=``, the first run's directory name)."""
    if text in HEURISTICS + MAPPING_HEURISTICS:
        return Policy(text)
    name, _, runs = text.rpartition("=")
    paths = tuple(Path(r) for r in runs.split(",") if r)
    if not paths:
        known = ", ".join(HEURISTICS + MAPPING_HEURISTICS)
        raise ValueError(f"{text!r}: give a heuristic ({known}) or NAME=RUN,...")
    return Policy(name or paths[0].name, paths)


def controller(policy: Policy, cell: str):
    from .evaluation import make_baseline
    from .policies import load_controller

    if not policy.runs:
        return make_baseline(policy.name)
    return load_controller(model_file(Path(cell)), policy.label)


def _key(preset: str, policy: Policy, cell: str) -> str:
    return f"{preset}|{policy.label}|{cell}"


def parse_scenarios(presets: str, extra: Sequence[str]) -> list[tuple[str, Scenario]]:
    """The suite's columns: each comma-separated preset, then each ``LABEL=SPEC`` (SPEC: what
    ``--scenario`` takes, e.g. ``'{"preset": "paper-crossing", "uav": {"count": 16}}'``)."""
    out = [(p.strip(), parse_scenario(p.strip())) for p in presets.split(",") if p.strip()]
    for text in extra:
        label, sep, spec = text.partition("=")
        if not sep or not label or not spec:
            raise ValueError(f"--scenario {text!r}: give LABEL=SPEC")
        out.append((label, parse_scenario(spec)))
    return out


def run_cell(
    scenario: Scenario, policy: Policy, cell: str, args: argparse.Namespace
) -> dict[str, Any]:
    """One (scenario, policy, run): its statistics, or why it could not fly there."""
    if policy.safety:
        scenario = scenario.with_overrides({"safety": {"mode": policy.safety}})
    try:
        result = run_episodes(
            controller(policy, cell),
            address=list(args.server) if args.server else None,
            scenario=scenario,
            episodes=args.episodes,
            arenas=args.arenas,
            seed=args.seed,
        )
    except ValueError as e:  # another observation layout, or frontier on a preset that does not map
        return {"error": str(e)}
    stats = statistics(result)
    return {"stats": {k: stats[k].to_dict() for k in SHOWN}, "wall_s": result.wall_s}


def aggregate(cells: list[dict[str, Any]]) -> dict[str, Any]:
    """A row's figures over its runs: the one run's estimates with their intervals, or the mean
    over runs with the spread; an error when no run could fly."""
    flown = [c for c in cells if "stats" in c]
    if not flown:
        return {"error": cells[0].get("error", "not run") if cells else "not run"}
    out: dict[str, Any] = {"runs": len(flown)}
    for k in SHOWN:
        values = [c["stats"][k]["value"] for c in flown]
        if len(flown) == 1:
            out[k] = flown[0]["stats"][k]
        else:
            finite = [v for v in values if math.isfinite(v)]
            mean = sum(finite) / len(finite) if finite else math.nan
            low, high = (min(finite), max(finite)) if finite else (math.nan, math.nan)
            out[k] = {"value": mean, "low": low, "high": high, "n": len(finite), "spread": True}
    return out


def _format(e: dict[str, Any], digits: int, scale: float) -> str:
    text = Estimate(e["value"], e["low"], e["high"], e["n"]).format(digits, scale)
    return text.replace("[", "(").replace("]", ")").replace(", ", "–") if e.get("spread") else text


def table(rows: list[tuple[str, str, dict[str, Any]]]) -> str:
    """Markdown: a row per (preset, policy)."""
    from .eval_stats import COLUMNS

    header = ["preset", "policy", "runs", *(COLUMNS[k][0] for k in SHOWN)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for preset, label, agg in rows:
        if "error" in agg:
            blank = [""] * (len(SHOWN) - 1)
            cells = [preset, label, "0", f"not flown: {agg['error'][:80]}", *blank]
        else:
            cells = [preset, label, str(agg["runs"])]
            cells += [_format(agg[k], COLUMNS[k][1], COLUMNS[k][2]) for k in SHOWN]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bench_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-env-bench",
        description="The benchmark suite: every preset × every policy (× training seeds) on "
        "fixed evaluation episodes; a Markdown/JSON table with 95% intervals and a figure.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--presets", default=",".join(PRESETS), help="comma-separated presets")
    p.add_argument(
        "--scenario",
        action="append",
        default=[],
        metavar="LABEL=SPEC",
        help="another column: a preset, .json/.toml file or JSON text under LABEL (e.g. more "
        'UAVs than trained: crossing-16=\'{"preset": "paper-crossing", "uav": '
        '{"count": 16}}\'); repeatable',
    )
    p.add_argument(
        "--policy",
        action="append",
        default=None,
        metavar="POLICY",
        help=f"a heuristic ({', '.join(HEURISTICS + MAPPING_HEURISTICS)}) or NAME=RUN[,RUN...] "
        f"(one run per training seed); repeatable (default: {', '.join(HEURISTICS)}; "
        f"{', '.join(MAPPING_HEURISTICS)} flies only where the scenario maps)",
    )
    p.add_argument("--safety", choices=("shield", "monitor"), default=None, help="add +DAA rows")
    p.add_argument("--episodes", type=int, default=50, help="arena episodes per cell")
    p.add_argument("--seed", type=int, default=DEFAULT_EVAL_SEED, help="episode k uses seed + k")
    p.add_argument("--arenas", type=int, default=16, help="arenas stepped together")
    p.add_argument("--server", action="append", default=None, metavar="HOST:PORT")
    p.add_argument("--out", type=Path, default=Path("bench"), help="bench.json/.md/.png go here")
    p.add_argument("--no-plot", action="store_true", help="no figure")
    return p


def bench_cli(argv: Sequence[str] | None = None) -> int:
    from tqdm import tqdm

    args = bench_parser().parse_args(argv)
    scenarios = parse_scenarios(args.presets, args.scenario)
    policies = [parse_policy(t) for t in (args.policy or HEURISTICS)]
    if args.safety:
        policies += [Policy(p.name, p.runs, args.safety) for p in policies]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / RESULTS
    done: dict[str, Any] = json.loads(path.read_text())["cells"] if path.exists() else {}
    setting = {"episodes": args.episodes, "seed": args.seed}
    todo = [(sc, po, c) for sc in scenarios for po in policies for c in po.cells()]
    bar = tqdm(todo, desc="uav-env-bench", unit="cell", file=sys.stderr)
    for (label, scenario), policy, cell in bar:
        key = _key(label, policy, cell)
        bar.set_postfix_str(f"{label} {policy.label}")
        if done.get(key, {}).get("setting") == setting:
            continue
        done[key] = {"setting": setting, **run_cell(scenario, policy, cell, args)}
        save_atomically(path, lambda p: Path(p).write_text(json.dumps({"cells": done}, indent=1)))
    rows = [
        (label, po.label, aggregate([done[_key(label, po, c)] for c in po.cells()]))
        for label, _ in scenarios
        for po in policies
    ]
    text = table(rows)
    (args.out / "bench.md").write_text(text + "\n")
    print(text)
    if not args.no_plot:
        from .plots import bench_figure

        print(f"wrote {bench_figure(rows, args.out / 'bench.png')}", file=sys.stderr)
    return 0
