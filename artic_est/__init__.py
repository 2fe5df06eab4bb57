"""artic-est: motion-capture markers to joint angles of any URDF body, on Pinocchio."""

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
