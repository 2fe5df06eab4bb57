"""artic-est: motion-capture markers to joint angles of any URDF body, on Pinocchio.

The public names load on first use (PEP 562): `import artic_est` imports no Pinocchio, SciPy or numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import ArticError, CalibrationError, ConfigError, MarkerDataError, TrackingError
from .lazy import lazy_names

if TYPE_CHECKING:
    from .assignment import LabellingFilter
    from .calibration import CalibrationResult, calibrate
    from .config import ModelConfig, load_config
    from .ekf import Estimate, JerkEKF
    from .ik import IKResult, solve_ik
    from .model import MarkerModel
    from .parameters import Parameters
    from .smoother import Smoothed, rts_smooth
    from .sources import MarkerData, read_markers, simulate, write_markers
    from .tracking import Track, track_recording

_LAZY = {  # public name -> the submodule that defines it
    "LabellingFilter": "assignment",
    "CalibrationResult": "calibration",
    "calibrate": "calibration",
    "ModelConfig": "config",
    "load_config": "config",
    "Estimate": "ekf",
    "JerkEKF": "ekf",
    "IKResult": "ik",
    "solve_ik": "ik",
    "MarkerModel": "model",
    "Parameters": "parameters",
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
    "LabellingFilter",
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


__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
