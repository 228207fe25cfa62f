"""`RunConfig`: one training run as the command line describes it, saved as train_config.json;
and what the training and evaluation commands share (atomic saves, JSON-safe values, help)."""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .scenario import Scenario

#: File name of the run description inside a run directory.
TRAIN_CONFIG = "train_config.json"
#: File name of the run summary inside a run directory.
SUMMARY = "summary.json"
#: Folder of a run's checkpoints, ``model_<agent steps>_steps<suffix>`` (.zip SB3, .pt TorchRL).
CHECKPOINTS = "checkpoints"
_CHECKPOINT_NAME = re.compile(r"model_(\d+)_steps\.[a-z]+")


def checkpoint_steps(path: Path) -> int | None:
    """The agent steps a checkpoint's file name ``model_<steps>_steps.<ext>`` gives, else None."""
    match = _CHECKPOINT_NAME.fullmatch(path.name)
    return int(match.group(1)) if match else None


def latest_checkpoint(run_dir: Path, suffix: str) -> tuple[Path, int] | None:
    """The newest ``checkpoints/model_<steps>_steps<suffix>`` of a run and its steps, if any."""
    found = [(p, checkpoint_steps(p)) for p in (run_dir / CHECKPOINTS).glob(f"model_*{suffix}")]
    return max(((p, n) for p, n in found if n is not None), key=lambda f: f[1], default=None)


#: What a finished run directory holds, by trainer: the first found is the run's model.
MODEL_FILES = ("independent.json", "final_model.zip", "final_model.pt")


def model_file(path: Path) -> Path:
    """The model of a run directory (``independent.json``, ``final_model.zip`` or
    ``final_model.pt``), or `path` itself when it is a file."""
    path = Path(path)
    if path.is_dir():
        for name in MODEL_FILES:
            if (path / name).exists():
                return path / name
        raise FileNotFoundError(f"{path}: no {', '.join(MODEL_FILES)}")
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}")
    return path


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's defaults formatter, without the defaults that say nothing: none where the help
    already names its default, and none of None or of a flag's False."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False:
            return text
        return super()._get_help_string(action)


@dataclass
class RunConfig:
    """Everything a training run depends on (what `--resume` and reproduction need)."""

    out: Path
    preset: str
    framework: str = "sb3"
    scenario: Scenario = field(default_factory=Scenario)
    mix: list[Scenario] = field(default_factory=list)
    """More scenarios trained at once with `scenario` (``--mix``), the arenas split evenly
    among them all (TorchRL: one scenario per block of ranks, `distributed.shard_scenarios`)."""
    curriculum: bool = False
    """Train `scenario` and `mix` in stages (``--curriculum``, `uav_env_train.curriculum`):
    stage k on the first k + 1, equal shares of the budget."""
    hparams: dict[str, Any] = field(default_factory=dict)
    policy: str = "mlp"
    """The policy family (``--policy``, `uav_env_train.families`)."""
    timesteps: int = 1_000_000
    arenas: int = 16
    seed: int = 0
    servers: list[str] = field(default_factory=list)
    checkpoint_every: int = 0
    mappo: bool = False
    critic: str = "obs"
    """MAPPO's critic input (``--critic``): "obs" (every UAV's observation of the arena) or
    "state" (the server's global state and the UAV's own observation)."""
    stream: bool = False
    failover: bool = False
    independent: bool = False
    """One PPO learner per UAV index, each in its own process (agent views), not one shared."""
    on_missing: str = "fail"
    """Independent learners: what the others do when one is missing ("fail" or "hover")."""
    threads: int | None = None
    """Torch threads per process; None: `uav_env_train.distributed.default_threads`."""
    device: str = "auto"
    """Where the learner runs: "auto" (a GPU when there is one), "cpu" or "cuda"."""
    distributed: bool = False
    """This process is one rank of a torchrun group (not saved: a run resumes at any world
    size, distributed or not)."""
    resume: bool = False
    progress: bool = True
    verbose: int = 0

    def scenarios(self) -> list[Scenario]:
        """Every scenario the run trains on: `scenario`, then each of `mix`."""
        return [self.scenario, *self.mix]

    def address(self) -> list[str] | None:
        """`VectorClient` address: the servers given, or None for an embedded LocalServer."""
        return list(self.servers) or None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["out"] = str(self.out)
        d["scenario"] = self.scenario.to_dict()
        d["mix"] = [m.to_dict() for m in self.mix]
        for transient in ("distributed", "resume", "progress", "verbose"):
            d.pop(transient)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        d = dict(d)
        d["out"] = Path(d["out"])
        d["scenario"] = Scenario.from_dict(d.get("scenario") or {})
        d["mix"] = [Scenario.from_dict(m) for m in d.get("mix") or []]
        known = cls.__dataclass_fields__
        return cls(**{k: v for k, v in d.items() if k in known})

    def save(self) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / TRAIN_CONFIG
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, run_dir: Path) -> RunConfig:
        return cls.from_dict(json.loads((run_dir / TRAIN_CONFIG).read_text()))


def save_atomically(path: str | os.PathLike[str], write: Callable[[str], Any]) -> None:
    """Saves `path` by `write(temporary_path)` next to it, then renames it into place, so a run
    killed while saving never leaves a truncated file under a name that `--resume` picks up
    (the temporary name starts with a dot and keeps the suffix that savers expect)."""
    path = Path(path)
    partial = path.with_name(f".partial-{path.name}")
    write(str(partial))
    os.replace(partial, path)


def json_safe(value: Any) -> Any:
    """`value` with NaN and infinities replaced by None (JSON has neither), recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value


def write_summary(
    cfg: RunConfig,
    *,
    framework: str,
    agent_steps: int,
    wall_s: float,
    history: list[dict[str, float]],
    resumed_from: int | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Writes summary.json: steps, wall time, machine, the metrics of the last rollouts, and
    `extra` (e.g. what a distributed run checked)."""
    tail = history[-5:]
    final = {}
    if tail:
        for key in tail[-1]:
            values = [row[key] for row in tail if key in row and math.isfinite(row[key])]
            final[key] = sum(values) / len(values) if values else math.nan
    summary = {
        "out": str(cfg.out),
        "framework": framework,
        "preset": cfg.preset,
        "agent_steps": agent_steps,
        "resumed_from": resumed_from,
        "wall_s": round(wall_s, 1),
        "machine": f"{platform.machine()}, {_cpu_count()} CPUs, {platform.python_version()}",
        "final_metrics": final,
        **(extra or {}),
        "history": history,
    }
    (cfg.out / SUMMARY).write_text(json.dumps(json_safe(summary), indent=2) + "\n")
    return summary


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
