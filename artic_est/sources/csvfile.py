"""CSV marker files: `time,<name>_x,<name>_y,<name>_z,...`, in metres unless a first line `# units: mm`.

Comment lines (starting with `#`) may precede the header; `# units: mm` (or `cm`, `m`) sets the
unit of the coordinates. Time is in seconds. An empty cell or NaN is a missing coordinate.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re

from ..errors import MarkerDataError
from .base import MarkerData, atomic_output, checked, estimate_rate, parse_numbers, read_text, unit_scale

_LAYOUT = "the header is time,<name>_x,<name>_y,<name>_z,... with one triplet per marker"
_UNITS_LINE = re.compile(r"#\s*units\s*:\s*(\S+)\s*$", re.IGNORECASE)


def read_csv(path: str | os.PathLike[str]) -> MarkerData:
    """Read a CSV marker file.

    Args:
        path: The .csv file.

    Returns:
        The recording in [m], times in [s], rate estimated from the times in [Hz].

    Raises:
        MarkerDataError: a malformed header or a bad cell (named by line and column), fewer than two frames.
    """
    source = os.fspath(path)
    reader = csv.reader(io.StringIO(read_text(source)))
    units, header, header_line = "m", None, 0
    rows, numbers = [], []
    for row in reader:
        if not any(cell.strip() for cell in row):
            continue
        if header is None and row[0].lstrip().startswith("#"):
            match = _UNITS_LINE.match(",".join(row).strip())
            units = match.group(1) if match else units
            continue
        if header is None:
            header, header_line = [cell.strip() for cell in row], reader.line_num
            labels = _labels(header, header_line, source)
            continue
        if len(row) < len(header) or any(cell.strip() for cell in row[len(header):]):
            raise MarkerDataError(
                f"{source}: line {reader.line_num}: {len(row)} cells but the header (line {header_line}) has {len(header)} columns"
            )
        rows.append(row[: len(header)])
        numbers.append(reader.line_num)
    if header is None:
        raise MarkerDataError(f"{source}: empty CSV file; {_LAYOUT}")
    scale = unit_scale(units, f"{source}: '# units:' line")
    table = parse_numbers(rows, numbers, header, source, required=(0,))
    times = table[:, 0]
    markers = table[:, 1:].reshape(len(rows), len(labels), 3) * scale
    return checked(source, times, markers, labels, estimate_rate(times, source))


def write_csv(path: str | os.PathLike[str], data: MarkerData, units: str = "m") -> None:
    """Write a recording as CSV, every number exact (shortest round-trip form), missing ones empty.

    Args:
        path: The .csv file to write; replaced only once it is complete.
        data: The recording; labels may not hold commas, quotes, line breaks or edge spaces.
        units: "m", or "mm" / "cm" (then a first line `# units: ...`).

    Raises:
        MarkerDataError: the data are invalid or the file cannot be written.
    """
    target = os.fspath(path)
    data = checked(target, data.times, data.markers, data.labels, data.rate)
    scale = unit_scale(units, f"{target}: units")
    bad = [label for label in data.labels if not label or label != label.strip() or any(c in label for c in ',"\r\n')]
    if bad:
        raise MarkerDataError(f"{target}: labels {bad} are empty or hold a comma, quote, line break or edge space; rename them")
    header = ["time"] + [f"{label}_{axis}" for label in data.labels for axis in "xyz"]
    values = data.markers.reshape(len(data), -1) / scale
    with atomic_output(target) as tmp, open(tmp, "w", newline="\n") as f:
        if scale != 1.0:
            f.write(f"# units: {units}\n")
        f.write(",".join(header) + "\n")
        for t, row in zip(data.times.tolist(), values.tolist()):
            f.write(",".join([repr(t)] + ["" if math.isnan(v) else repr(v) for v in row]) + "\n")


def _labels(header: list[str], line: int, source: str) -> list[str]:
    """The marker names of a CSV header row, or MarkerDataError naming the line and column."""
    if header[0].lower() != "time":
        raise MarkerDataError(f"{source}: line {line}, column 1 {header[0]!r}: expected 'time'; {_LAYOUT}")
    if len(header) == 1:
        raise MarkerDataError(f"{source}: line {line}: no marker columns after 'time'; {_LAYOUT}")
    labels = []
    for c in range(1, len(header), 3):
        name = header[c][:-2] if header[c].endswith("_x") else ""
        if not name:
            raise MarkerDataError(f"{source}: line {line}, column {c + 1} {header[c]!r}: expected '<name>_x'; {_LAYOUT}")
        for k, axis in ((1, "y"), (2, "z")):
            found = header[c + k] if c + k < len(header) else None
            if found != f"{name}_{axis}":
                found_text = repr(found) if found is not None else "the end of the line"
                raise MarkerDataError(
                    f"{source}: line {line}, column {c + k + 1}: expected '{name}_{axis}', found {found_text}; {_LAYOUT}"
                )
        labels.append(name)
    return labels
