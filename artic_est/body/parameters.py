"""The calibratable parameters `p`: their table (names, prior means, bounds, stds), built from a config.

Layout of `p` (P,): the fixed base pose (`base.x/y/z` [m] in the world and `base.rx/ry/rz`
[rad], the rotation vector of the deviation from the prior rotation, so world_R_root =
R_prior · exp(r)), then one length [m] per segment, then 3 offsets [m] per marker. A floating
base has no base parameters (its pose is in q).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..config import ModelConfig
from ..errors import ConfigError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Parameters:
    """The calibratable parameters: names, prior means, bounds and prior stds, each of shape (P,).

    `std == 0` holds a parameter at its value. Slices: `base` (6 for a fixed base, else empty),
    `segments` (one per segment), `offsets` (3 per marker, marker order).
    """

    names: tuple[str, ...]
    values: Array
    lower: Array
    upper: Array
    std: Array
    units: tuple[str, ...]
    base: slice
    segments: slice
    offsets: slice

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of a parameter by name."""
        return self.names.index(name)


def build_parameters(cfg: ModelConfig) -> Parameters:
    """The parameter table of a config: base pose (fixed base), segment lengths, marker offsets."""
    names: list[str] = []
    units: list[str] = []
    values: list[float] = []
    lower: list[float] = []
    upper: list[float] = []
    std: list[float] = []

    def add(name: str, value: float, s: float, unit: str, lo: float = -np.inf, hi: float = np.inf) -> None:
        names.append(name)
        values.append(value)
        std.append(s)
        units.append(unit)
        lower.append(lo)
        upper.append(hi)

    if cfg.base.mode != "floating":
        prior = cfg.base.prior
        for axis, x, s in zip("xyz", prior.xyz, prior.std_xyz):
            add(f"base.{axis}", x, s, "m")
        for axis, s in zip("xyz", prior.std_rot):
            add(f"base.r{axis}", 0.0, s, "rad")
    n_base = len(names)
    for seg in cfg.segments:
        add(f"{seg.joint}.length", seg.init, seg.std, "m", seg.min, seg.max)
    n_seg = len(names)
    for marker in cfg.markers:
        for axis, x in zip("xyz", marker.offset):
            add(f"{marker.name}.{axis}", x, marker.std, "m")
    return Parameters(
        names=tuple(names),
        values=np.array(values, dtype=float),
        lower=np.array(lower, dtype=float),
        upper=np.array(upper, dtype=float),
        std=np.array(std, dtype=float),
        units=tuple(units),
        base=slice(0, n_base),
        segments=slice(n_base, n_seg),
        offsets=slice(n_seg, len(names)),
    )


def parameter_covariance(cfg: ModelConfig, params: Parameters) -> Array | None:
    """The config's calibration covariance in `params.names` order (P, P): parameters it leaves out keep their prior variance."""
    if cfg.covariance is None:
        return None
    names, matrix = cfg.covariance
    index = {n: k for k, n in enumerate(params.names)}
    unknown = [n for n in names if n not in index]
    if unknown:
        raise ConfigError(
            f"{cfg.source}: calibration.parameter_names: '{unknown[0]}' is not a parameter of this model "
            f"(valid: {list(params.names)}); re-run calibrate or delete calibration.covariance"
        )
    out = np.diag(params.std**2)
    rows = np.array([index[n] for n in names], dtype=np.int64)
    out[np.ix_(rows, rows)] = matrix
    return out
