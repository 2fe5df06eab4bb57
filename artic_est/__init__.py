"""artic-est: motion-capture markers to joint angles of any URDF body, on Pinocchio."""

from .config import ModelConfig, load_config
from .errors import ArticError, CalibrationError, ConfigError, MarkerDataError, TrackingError
from .ik import IKResult, solve_ik
from .model import MarkerModel, Parameters

__all__ = [
    "ArticError",
    "CalibrationError",
    "ConfigError",
    "IKResult",
    "MarkerDataError",
    "MarkerModel",
    "ModelConfig",
    "Parameters",
    "TrackingError",
    "load_config",
    "solve_ik",
]
