"""What ``--scenario`` and ``--override`` mean, and the scenario file saved next to a model.

A scenario is a preset name plus overrides (`uav_env.vector.load_config` reads them from a dict,
JSON text or a .json/.toml file). Training saves the server's fully resolved scenario
(`EnvSpec.scenario_json`) as ``scenario.json``; passed back as overrides with no preset it
recreates exactly the scenario the model was trained on.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uav_env.vector import load_config

#: File name of the resolved scenario saved with every model.
SCENARIO_FILE = "scenario.json"


@dataclass
class Scenario:
    """A preset (None: the server's default, ``paper-crossing``) and overrides."""

    preset: str | None = "paper-crossing"
    overrides: dict[str, Any] = field(default_factory=dict)

    def with_overrides(self, *patches: Mapping[str, Any] | None) -> Scenario:
        """A copy with `patches` deep-merged onto the overrides, in order."""
        merged = copy.deepcopy(self.overrides)
        for patch in patches:
            if patch:
                deep_merge(merged, patch)
        return Scenario(self.preset, merged)

    def to_dict(self) -> dict[str, Any]:
        """As saved in train_config.json."""
        return {"preset": self.preset, "overrides": self.overrides}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scenario:
        """What `to_dict` saved."""
        return cls(d.get("preset"), dict(d.get("overrides") or {}))

    def history(self) -> int:
        """Frames per observation (``observation.history``) as the overrides set it; 1 when
        they do not (no preset stacks frames)."""
        return int((self.overrides.get("observation") or {}).get("history", 1) or 1)

    def client_kwargs(self) -> dict[str, Any]:
        """`preset` and `config` arguments of `VectorClient` and the adapters."""
        return {"preset": self.preset or "", "config": copy.deepcopy(self.overrides) or None}

    def describe(self) -> str:
        """Short text for logs: the preset and the overridden top-level keys."""
        if self.preset is None:  # a resolved scenario: everything is in the overrides
            return f"{self.overrides.get('name', 'custom')} (resolved)"
        keys = ", ".join(sorted(self.overrides))
        return self.preset + (f" + {{{keys}}}" if keys else "")


def deep_merge(base: dict[str, Any], patch: Mapping[str, Any]) -> dict[str, Any]:
    """Merges `patch` into `base` in place, objects key by key (as the server merges overrides)."""
    for key, value in patch.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            deep_merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)
    return base


def parse_scenario(text: str | None, default: str = "paper-crossing") -> Scenario:
    """``--scenario``: a preset name, a .json/.toml file or JSON text ("preset" key optional)."""
    if text is None:
        return Scenario(default, {})
    stripped = text.strip()
    if stripped.startswith("{") or Path(stripped).suffix in (".json", ".toml"):
        preset, overrides = load_config(stripped)
        # A resolved scenario (no "preset" key) carries its own preset's content.
        return Scenario(preset, overrides)
    return Scenario(stripped, {})


def parse_json_object(text: str | None, what: str) -> dict[str, Any]:
    """A JSON object given on the command line (or a path to a .json file holding one)."""
    if not text:
        return {}
    stripped = text.strip()
    data = json.loads(Path(stripped).read_text() if stripped.endswith(".json") else stripped)
    if not isinstance(data, dict):
        raise ValueError(f"{what} must be a JSON object, got {type(data).__name__}")
    return data


def save_resolved(scenario_json: str, directory: Path, name: str = SCENARIO_FILE) -> Path:
    """Writes the server's resolved scenario as ``scenario.json`` (or `name`), pretty-printed."""
    path = directory / name
    path.write_text(json.dumps(json.loads(scenario_json), indent=2) + "\n")
    return path


def load_resolved(path: Path) -> Scenario:
    """The scenario saved by `save_resolved` (recreated without a preset)."""
    return Scenario(None, json.loads(path.read_text()))
