"""`artic-est`: motion-capture markers to joint angles. Sub-commands stay thin: they call the library.

Units: metres, radians, seconds everywhere (flags included) unless a flag says otherwise.
"""

from __future__ import annotations

# Each command module registers its sub-command on import: this order is --help's listing.
from . import check, simulate, track, preview, plot, calibrate, export, batch  # noqa: F401  # isort: skip
from .calibrate import DEFAULT_CALIBRATION_S
from .common import COMMANDS, TUNE_SECONDS, StopOnSignals, Terminated, build_parser, command, main
from .track import EMBEDDED_DEMO

__all__ = [
    "COMMANDS",
    "DEFAULT_CALIBRATION_S",
    "EMBEDDED_DEMO",
    "TUNE_SECONDS",
    "StopOnSignals",
    "Terminated",
    "build_parser",
    "command",
    "main",
]
