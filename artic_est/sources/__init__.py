"""Marker sources: recordings in memory and marker files (C3D, TRC, Qualisys TSV, CSV, NPZ), simulated mocap, live streams.

The public names load on first use (PEP 562): importing a source module does not load the others.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .base import MarkerData, MarkerSource
    from .files import check_scale, read_markers, write_markers
    from .live import open_source
    from .sim import SimulatedSource, simulate
    from .sim_truth import Truth, read_truth, write_truth

_LAZY = {  # public name -> the submodule that defines it
    "MarkerData": "base",
    "MarkerSource": "base",
    "check_scale": "files",
    "read_markers": "files",
    "write_markers": "files",
    "open_source": "live",
    "SimulatedSource": "sim",
    "Truth": "sim_truth",
    "read_truth": "sim_truth",
    "simulate": "sim",
    "write_truth": "sim_truth",
}

__all__ = [
    "MarkerData",
    "MarkerSource",
    "SimulatedSource",
    "Truth",
    "check_scale",
    "open_source",
    "read_markers",
    "read_truth",
    "simulate",
    "write_markers",
    "write_truth",
]

__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
