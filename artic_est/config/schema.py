"""The config's schema: its value types (frozen dataclasses), defaults and the keys each mapping takes.

Lengths in [m], angles in [rad]; the fields are DESIGN.md's (Config (YAML)).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .urdf import UrdfInfo

DEFAULT_MARKER_STD_M = 0.003
DEFAULT_OFFSET_STD_M = 0.01
DEFAULT_JERK_PSD = 2.0e4  # rad^2/s^5 (revolute), used when a config names none
DEFAULT_PRISMATIC_JERK_PSD = 10.0  # m^2/s^5
DEFAULT_BASE_XYZ_JERK_PSD = 10.0  # m^2/s^5
DEFAULT_PREDICT_HZ = 1000.0
Vec3 = tuple[float, float, float]


def vec3(values: Iterable[float]) -> Vec3:
    """Three numbers as a Vec3 of floats (ValueError unless there are exactly three)."""
    x, y, z = (float(v) for v in values)
    return x, y, z


@dataclass(frozen=True)
class BasePrior:
    """Prior of world_T_root: mean xyz [m], rpy [rad] (URDF convention), stds per axis [m], [rad]."""

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    std_xyz: Vec3 = (0.05, 0.05, 0.05)
    std_rot: Vec3 = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class BaseConfig:
    """The URDF root link, `fixed` (calibrated constant pose) or `floating` (tracked free flyer)."""

    link: str
    mode: str = "fixed"
    prior: BasePrior = BasePrior()


@dataclass(frozen=True)
class SegmentConfig:
    """A calibrated joint-origin translation `length * axis` in the parent link's frame; lengths in [m]."""

    joint: str
    axis: Vec3
    init: float
    min: float
    max: float
    std: float


@dataclass(frozen=True)
class MarkerConfig:
    """A marker: parent link, offset (3,) in that link's frame [m], prior std of the offset [m]."""

    name: str
    link: str
    offset: Vec3
    std: float = DEFAULT_OFFSET_STD_M


@dataclass(frozen=True)
class CouplingConfig:
    """A soft prior `q[joint] ≈ ratio * q[follows]` with std [rad] (e.g. DIP ≈ 2/3 PIP)."""

    joint: str
    follows: str
    ratio: float
    std: float


@dataclass(frozen=True)
class ModelConfig:
    """A validated model config. Paths are absolute; `source` is the YAML file (None from a bare URDF).

    Attributes:
        marker_std: Measurement noise std per marker [m], in marker order.
        jerk_psd: Spectral density per tracked joint name, plus `base_xyz`, `base_rot` keys.
        predict_hz: `rates.predict_hz` [Hz], the rate a controller predicts at between frames
            (the paper's 1 kHz): `track --output-hz` without a value writes a row every 1/predict_hz s
            (the filter itself predicts to each frame's own time); kept in a calibrated YAML.
    """

    name: str
    urdf: Path
    urdf_info: UrdfInfo
    base: BaseConfig
    joints: tuple[str, ...]
    segments: tuple[SegmentConfig, ...]
    markers: tuple[MarkerConfig, ...]
    marker_std: tuple[float, ...]
    jerk_psd: Mapping[str, float]
    predict_hz: float = DEFAULT_PREDICT_HZ
    couplings: tuple[CouplingConfig, ...] = ()
    calibration: Mapping[str, Any] | None = None
    source: Path | None = None
    covariance: tuple[tuple[str, ...], Any] | None = None
    """The calibration's posterior covariance of the parameters: (names (P,), matrix (P, P)), or None."""


TOP_KEYS = ("name", "urdf", "base", "joints", "segments", "markers", "noise", "rates", "couplings", "calibration")
BASE_KEYS = ("link", "mode", "prior")
PRIOR_KEYS = ("xyz", "rpy", "std_xyz", "std_rot")
SEGMENT_KEYS = ("joint", "axis", "init", "min", "max", "std")
MARKER_KEYS = ("link", "offset", "std")
NOISE_KEYS = ("marker_std", "jerk_psd")
RATES_KEYS = ("predict_hz",)
COUPLING_KEYS = ("joint", "follows", "ratio", "std")

__all__ = [
    "BASE_KEYS",
    "COUPLING_KEYS",
    "DEFAULT_BASE_XYZ_JERK_PSD",
    "DEFAULT_JERK_PSD",
    "DEFAULT_MARKER_STD_M",
    "DEFAULT_OFFSET_STD_M",
    "DEFAULT_PREDICT_HZ",
    "DEFAULT_PRISMATIC_JERK_PSD",
    "MARKER_KEYS",
    "NOISE_KEYS",
    "PRIOR_KEYS",
    "RATES_KEYS",
    "SEGMENT_KEYS",
    "TOP_KEYS",
    "BaseConfig",
    "BasePrior",
    "CouplingConfig",
    "MarkerConfig",
    "ModelConfig",
    "SegmentConfig",
    "Vec3",
    "vec3",
]
