"""artic-est: motion-capture markers to joint angles of any URDF body, on Pinocchio."""

import os as _os
import sys as _sys

if "numpy" not in _sys.modules:
    # Every matrix here is small (at most a few hundred rows): BLAS threads only add overhead
    # (3x in calibration, 11x in the smoother on the hand). Set the variable yourself to override.
    _os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .calibration import CalibrationResult, calibrate
from .config import ModelConfig, load_config
from .ekf import Estimate, JerkEKF
from .errors import ArticError, CalibrationError, ConfigError, MarkerDataError, TrackingError
from .ik import IKResult, solve_ik
from .model import MarkerModel, Parameters
from .smoother import Smoothed, rts_smooth
from .sources import MarkerData, read_markers, simulate, write_markers
from .tracking import Track, track_recording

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
