"""artic-est: motion-capture markers to joint angles of any URDF body, on Pinocchio.

The public names load on first use (PEP 562): `import artic_est` imports no Pinocchio, SciPy or numba.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .errors import ArticError, CalibrationError, ConfigError, MarkerDataError, TrackingError

if TYPE_CHECKING:
    from .calibration import CalibrationResult, calibrate
    from .config import ModelConfig, load_config
    from .ekf import Estimate, JerkEKF
    from .ik import IKResult, solve_ik
    from .model import MarkerModel, Parameters
    from .smoother import Smoothed, rts_smooth
    from .sources import MarkerData, read_markers, simulate, write_markers
    from .tracking import Track, track_recording

_LAZY = {  # public name -> the submodule that defines it
    "CalibrationResult": "calibration",
    "calibrate": "calibration",
    "ModelConfig": "config",
    "load_config": "config",
    "Estimate": "ekf",
    "JerkEKF": "ekf",
    "IKResult": "ik",
    "solve_ik": "ik",
    "MarkerModel": "model",
    "Parameters": "model",
    "Smoothed": "smoother",
    "rts_smooth": "smoother",
    "MarkerData": "sources",
    "read_markers": "sources",
    "simulate": "sources",
    "write_markers": "sources",
    "Track": "tracking",
    "track_recording": "tracking",
}

__all__ = [
    "ArticError",
    "CalibrationError",
    "CalibrationResult",
    "ConfigError",
    "Estimate",
    "IKResult",
    "JerkEKF",
    "MarkerData",
    "MarkerDataError",
    "MarkerModel",
    "ModelConfig",
    "Parameters",
    "Smoothed",
    "Track",
    "TrackingError",
    "calibrate",
    "load_config",
    "read_markers",
    "rts_smooth",
    "simulate",
    "solve_ik",
    "track_recording",
    "write_markers",
]


def __getattr__(name: str) -> Any:
    """Import the submodule that defines a public name on its first use, and keep the name."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
