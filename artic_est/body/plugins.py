"""The reference plugins shipped with the package: `plugins/<name>/model.yaml`, from a checkout or the wheel."""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from ..errors import ConfigError


def _plugin_dir() -> Path:
    """Folder holding the reference plugins: the checkout's `plugins/` or the wheel's copy."""
    checkout = Path(__file__).resolve().parents[2] / "plugins"
    if checkout.is_dir():
        return checkout
    return Path(str(importlib.resources.files("artic_est") / "_data" / "plugins"))


def plugin_names() -> list[str]:
    """Names of the installed reference plugins."""
    return sorted(p.name for p in _plugin_dir().iterdir() if (p / "model.yaml").is_file())


def plugin_config_path(name: str) -> Path:
    """`plugins/<name>/model.yaml`, or ConfigError listing the plugins."""
    path = _plugin_dir() / name / "model.yaml"
    if not path.is_file():
        raise ConfigError(f"name: '{name}' is not a plugin; valid plugins: {plugin_names()}")
    return path
