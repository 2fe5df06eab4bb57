"""What the figure tests share (tests/test_plots.py, tests/cli/test_plot.py): a PNG's size against the layout, a recording to draw."""

from __future__ import annotations

import struct
from pathlib import Path

import matplotlib.image

from artic_est.cli import main
from artic_est.plots import DPI, FIG_WIDTH_IN, HEADER_IN, ROW_HEIGHT_IN

from conftest import INDEX_FINGER

N_JOINTS = 4  # the index finger


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's signature and IHDR chunk; fails on anything that is not a PNG."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def expected_size(rows: int) -> tuple[int, int]:
    """(width, height) [px] of a figure of `rows` panels."""
    return round(FIG_WIDTH_IN * DPI), round((HEADER_IN + ROW_HEIGHT_IN * rows) * DPI)


def check_png(path: Path, rows: int) -> None:
    """A PNG of `rows` panels with something drawn."""
    assert png_size(path) == expected_size(rows)
    image = matplotlib.image.imread(path)
    assert image.shape[:2] == expected_size(rows)[::-1]
    assert image[..., :3].std() > 0.05  # something is drawn


def simulated_recording(folder: Path) -> Path:
    """A 1 s simulated recording (with its truth beside it) of the index finger, written by `artic-est simulate`."""
    markers = folder / "trial.npz"
    assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "1", "--occlusion", "0.1", "--out", str(markers)]) == 0
    return markers
