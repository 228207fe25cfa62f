"""Scenario overrides: `load_config` reads them from a dict, JSON text or a .json/.toml file."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Scenario overrides as the clients take them: a dict, JSON object text, or a file path.
Config = Mapping[str, Any] | str | os.PathLike[str] | None


def load_config(config: Config) -> tuple[str | None, dict[str, Any]]:
    """Reads scenario overrides: a dict, a JSON object text, or a .json/.toml file.

    Returns (preset named inside it under the key "preset" or None, remaining overrides).
    """
    if config is None:
        return None, {}
    if isinstance(config, Mapping):
        data = dict(config)
    else:
        text = os.fspath(config)
        if isinstance(config, str) and text.lstrip().startswith("{"):
            data = json.loads(text)
        else:
            path = Path(text)
            if path.suffix == ".toml":
                if sys.version_info >= (3, 11):
                    import tomllib
                else:  # pragma: no cover
                    import tomli as tomllib
                data = tomllib.loads(path.read_text())
            elif path.suffix == ".json":
                data = json.loads(path.read_text())
            else:
                raise ValueError(f"config file must end in .json or .toml: {path}")
    if not isinstance(data, dict):
        raise ValueError(f"config must be a JSON/TOML object, got {type(data).__name__}")
    preset = data.pop("preset", None)
    return preset, data
