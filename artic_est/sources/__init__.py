"""Marker sources: recordings in memory and marker files (C3D, TRC, Qualisys TSV, CSV, NPZ), simulated mocap."""

from .base import MarkerData, MarkerSource
from .files import check_scale, read_markers, write_markers
from .sim import SimulatedSource, Truth, read_truth, simulate, write_truth

__all__ = [
    "MarkerData",
    "MarkerSource",
    "SimulatedSource",
    "Truth",
    "check_scale",
    "read_markers",
    "read_truth",
    "simulate",
    "write_markers",
    "write_truth",
]
