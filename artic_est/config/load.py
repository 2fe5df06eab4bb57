"""Reading a config: the YAML file (a key written twice refused), then `parse_config`; a bare URDF's implied config."""

from __future__ import annotations

from pathlib import Path

import yaml

from ..errors import ConfigError
from .parse import parse_config
from .schema import TOP_KEYS, ModelConfig


class _UniqueKeyLoader(yaml.SafeLoader):
    """A SafeLoader that refuses a key written twice in one mapping (e.g. two markers named alike)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key '{key}' (each name once)", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a syntax error or a duplicate key becomes one line with its line number."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file; check the path")
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown line"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: YAML syntax error at {where}: {problem}; fix the syntax there") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a YAML mapping with keys {list(TOP_KEYS)}; the file is empty or a list")
    return data


def load_config(path: str | Path) -> ModelConfig:
    """Load and validate a model config YAML file."""
    path = Path(path).resolve()
    data = load_yaml(path)
    return parse_config(data, path)


def config_from_urdf(urdf: str | Path) -> ModelConfig:
    """The config a bare URDF implies: `marker_<name>` links as markers, every movable joint tracked."""
    urdf = Path(urdf).resolve()
    return parse_config({"urdf": str(urdf), "name": urdf.stem}, None)
