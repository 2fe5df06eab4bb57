"""artic-est: motion-capture markers to joint angles of any URDF body, on Pinocchio.

The public names load on first use (PEP 562): `import artic_est` imports no Pinocchio, SciPy or numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import ArticError, CalibrationError, ConfigError, MarkerDataError, TrackingError
from .lazy import lazy_names

if TYPE_CHECKING:
    from .body.ik import IKResult, solve_ik
    from .body.model import MarkerModel
    from .body.parameters import Parameters
    from .calibration import CalibrationResult, calibrate
    from .config import ModelConfig, load_config
    from .sources import MarkerData, read_markers, simulate, write_markers
    from .tracking.ekf import Estimate, JerkEKF
    from .tracking.labelling import LabellingFilter
    from .tracking.recording import Track, track_recording
    from .tracking.smoother import Smoothed, rts_smooth

_LAZY = {  # public name -> the submodule that defines it
    "LabellingFilter": "tracking",
    "CalibrationResult": "calibration",
    "calibrate": "calibration",
    "ModelConfig": "config",
    "load_config": "config",
    "Estimate": "tracking",
    "JerkEKF": "tracking",
    "IKResult": "body",
    "solve_ik": "body",
    "MarkerModel": "body",
    "Parameters": "body",
    "Smoothed": "tracking",
    "rts_smooth": "tracking",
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
