"""The YAML model config: schema, loading and validation, every mistake one line naming file, key and fix.

Schema (DESIGN.md): name, urdf, base {link, mode, prior {xyz, rpy, std_xyz, std_rot}}, joints,
segments [{joint, axis, init, min, max, std}], markers {name: {link, offset, std}},
noise {marker_std, jerk_psd}, rates {predict_hz}, couplings [{joint, follows, ratio, std}] and the
`calibration:` block a calibrated file carries. Lengths in [m], angles in [rad].

Modules, each importing only those listed before it:

    schema.py   the value types (ModelConfig and its parts), defaults, the keys each mapping takes
    checker.py  one value checked against its type (number, std, vector, a name among the valid)
    parse.py    parse_config: a mapping validated section by section against the URDF
    load.py     load_config (the YAML file, a duplicate key refused), config_from_urdf
"""

from __future__ import annotations

from .load import config_from_urdf, load_config, load_yaml
from .parse import parse_config
from .schema import *  # noqa: F403 - the value types, defaults and keys (schema.__all__)
from .schema import __all__ as _schema_names

__all__ = [*_schema_names, "config_from_urdf", "load_config", "load_yaml", "parse_config"]
