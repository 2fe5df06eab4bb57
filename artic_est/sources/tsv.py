"""Qualisys Track Manager TSV exports of 3D marker trajectories (read only).

Layout: a header block of `KEY<TAB>value ...` lines (NO_OF_FRAMES, FREQUENCY, MARKER_NAMES, ...),
optionally a column row `Frame Time <name> X <name> Y <name> Z ...`, then one row per frame, in mm.
Without a Time column the time of row k is k / FREQUENCY. An empty cell, `nan`, or an exact
(0, 0, 0) triplet is a missing marker.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData, check_frame_count, checked, estimate_rate, parse_numbers, read_text

_MM = 1e-3  # [m] per mm; QTM exports 3D data in mm


def read_tsv(path: str | os.PathLike[str], allow_truncated: bool = False) -> MarkerData:
    """Read a Qualisys TSV file of 3D marker data.

    Args:
        path: The .tsv file.
        allow_truncated: Read a file with fewer rows than its header announces (with a warning).

    Returns:
        The recording in [m], labels from MARKER_NAMES, times from the Time column (else
        k / FREQUENCY) in [s], rate FREQUENCY in [Hz] (else estimated from the times).

    Raises:
        MarkerDataError: not a 3D TSV export, a missing column, a bad cell (named by line and column), a rate <= 0.
    """
    source = os.fspath(path)
    lines = read_text(source).splitlines()
    header: dict[str, list[str]] = {}
    columns, columns_line, start = None, 0, len(lines)
    for i, line in enumerate(lines):
        cells = [cell.strip() for cell in line.split("\t")]
        if not cells[0]:
            continue
        if _is_number(cells[0]):
            start = i
            break
        first_name = header.get("MARKER_NAMES", [""])[0]
        if cells[0] in ("Frame", "Time") or cells[0] == f"{first_name} X":
            columns, columns_line = _trim(cells), i + 1
        else:
            header[cells[0]] = [cell for cell in cells[1:] if cell]
    names = header.get("MARKER_NAMES")
    if not names:
        raise MarkerDataError(f"{source}: not a Qualisys TSV file (no MARKER_NAMES line before the data)")
    included = header.get("DATA_INCLUDED", ["3D"])[0]
    if included != "3D":
        raise MarkerDataError(f"{source}: DATA_INCLUDED is {included!r}; export 3D marker trajectories")
    frequency = _frequency(header, source)

    rows = [(_trim([c.strip() for c in line.split("\t")]), number) for number, line in enumerate(lines[start:], start + 1)]
    rows = [(cells, number) for cells, number in rows if cells]
    if columns is None:  # no column row: x y z per marker, perhaps after Frame and Time
        coords = [f"{name} {axis}" for name in names for axis in "XYZ"]
        columns = coords if not rows or len(rows[0][0]) <= len(coords) else ["Frame", "Time"] + coords
    missing = [f"{name} {axis}" for name in names for axis in "XYZ" if f"{name} {axis}" not in columns]
    if missing:
        raise MarkerDataError(f"{source}: line {columns_line}: no column {missing[0]!r} for a marker of MARKER_NAMES")
    for cells, number in rows:
        if len(cells) > len(columns):
            raise MarkerDataError(f"{source}: line {number}: {len(cells)} cells but there are {len(columns)} columns")
    time_col = columns.index("Time") if "Time" in columns else None
    table = parse_numbers(
        [cells + [""] * (len(columns) - len(cells)) for cells, _ in rows],
        [number for _, number in rows],
        columns,
        source,
        required=() if time_col is None else (time_col,),
    )
    xyz = table[:, [columns.index(f"{name} {axis}") for name in names for axis in "XYZ"]]
    markers = xyz.reshape(len(table), len(names), 3) * _MM
    markers[(markers == 0).all(axis=2)] = np.nan
    if time_col is not None:
        times = table[:, time_col]
    elif frequency is not None:
        times = np.arange(len(table)) / frequency
    else:
        raise MarkerDataError(f"{source}: no FREQUENCY in the header and no Time column; export either")
    check_frame_count(source, "NO_OF_FRAMES", header.get("NO_OF_FRAMES", [None])[0], len(table), allow_truncated)
    return checked(source, times, markers, names, frequency or estimate_rate(times, source))


def _frequency(header: dict[str, list[str]], source: str) -> float | None:
    """FREQUENCY in [Hz] from the header, None if absent; MarkerDataError unless a positive number."""
    if "FREQUENCY" not in header:
        return None
    text = (header["FREQUENCY"] or [""])[0]
    if not _is_number(text) or not float(text) > 0:
        raise MarkerDataError(f"{source}: FREQUENCY is {text or 'empty'}; write the capture rate in Hz, a positive number")
    return float(text)


def _trim(cells: list[str]) -> list[str]:
    """The cells without trailing empty ones."""
    while cells and not cells[-1]:
        cells.pop()
    return cells


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
