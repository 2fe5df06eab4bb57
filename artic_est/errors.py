"""The exceptions artic-est raises. Every message is one line: what, where, and the fix."""


class ArticError(Exception):
    """Base class of every error artic-est raises on bad input."""


class ConfigError(ArticError):
    """A model config (YAML) or URDF is invalid."""


class MarkerDataError(ArticError):
    """A marker file or in-memory marker array is invalid."""


class CalibrationError(ArticError):
    """The data cannot determine the calibration."""


class TrackingError(ArticError):
    """The filter was given input it cannot use (time going backwards, a wrong shape)."""
