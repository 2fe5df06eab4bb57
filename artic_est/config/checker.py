"""The config's field checker: one value checked against its type, a failure one line naming file, key and fix."""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Any, NoReturn

from ..errors import ConfigError
from .schema import Vec3, vec3

_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


class _Checker:
    """Raises ConfigError prefixed with the file name; knows the schema's value types."""

    def __init__(self, path: Path | str) -> None:
        self.path = path

    def fail(self, key: str, message: str) -> NoReturn:
        raise ConfigError(f"{self.path}: {key}: {message}")

    def keys(self, mapping: Any, allowed: tuple[str, ...], where: str) -> dict:
        if not isinstance(mapping, dict):
            self.fail(where or "top level", f"expected a mapping of {list(allowed)}, got {type(mapping).__name__}")
        for key in mapping:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f"did you mean '{close[0]}'?" if close else f"valid keys are {list(allowed)}"
                self.fail(f"{where}.{key}" if where else str(key), f"unknown key; {hint}")
        return mapping

    def number(self, value: Any, key: str) -> float:
        if isinstance(value, str) and _NUMBER.match(value.strip()):
            value = float(value)  # PyYAML reads 2e4 (no dot) as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, f"{value!r} is not a finite number; write a number such as 0.01")
        return float(value)

    def std(self, value: Any, key: str) -> float:
        value = self.number(value, key)
        if value < 0:
            self.fail(key, f"std {value} is negative; write 0 to hold the value or a positive std")
        return value

    def vector(self, value: Any, key: str, n: int = 3) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)):
            self.fail(key, f"{value!r} is not a list; write {n} numbers like [0, 0, 0]")
        if len(value) != n:
            self.fail(key, f"has {len(value)} values; write exactly {n}")
        return tuple(self.number(v, f"{key}[{i}]") for i, v in enumerate(value))

    def vector_or_scalar(self, value: Any, key: str) -> Vec3:
        if isinstance(value, (list, tuple)):
            return vec3(self.vector(value, key))
        return (self.number(value, key),) * 3

    def name_in(self, value: Any, valid: tuple[str, ...], key: str, what: str) -> str:
        if value not in valid:
            close = difflib.get_close_matches(str(value), valid, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            self.fail(key, f"'{value}' is not a {what} of the URDF{hint}; valid {what}s: {list(valid)}")
        return value
