"""OpenSim TRC marker files (`PathFileType 4 (X/Y/Z)`), tab separated.

Layout: line 1 `PathFileType 4 (X/Y/Z) <name>`; line 2 the keys `DataRate CameraRate NumFrames
NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames`; line 3 their values; line 4
`Frame# Time <name> . . <name> ...`; line 5 `X1 Y1 Z1 X2 ...`; then one row per frame (blank lines
skipped). An empty cell or NaN is a missing coordinate.
"""

from __future__ import annotations

import math
import os

from ..errors import MarkerDataError
from .base import MarkerData, atomic_output, check_frame_count, checked, parse_numbers, read_text, unit_scale

_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames")


def read_trc(path: str | os.PathLike[str], allow_truncated: bool = False) -> MarkerData:
    """Read a TRC file.

    Args:
        path: The .trc file; Units mm, cm or m.
        allow_truncated: Read a file with fewer rows than its header announces (with a warning).

    Returns:
        The recording in [m], times from the Time column in [s], rate DataRate in [Hz].

    Raises:
        MarkerDataError: not a TRC file, a bad header or cell (named by line and column), a rate <= 0.
    """
    source = os.fspath(path)
    lines = read_text(source).splitlines()
    if not lines or not lines[0].startswith("PathFileType"):
        raise MarkerDataError(f"{source}: not a TRC file (line 1 does not start with 'PathFileType')")
    if len(lines) < 5:
        raise MarkerDataError(f"{source}: truncated TRC file: {len(lines)} lines, the header alone has 5")
    header = dict(zip((c.strip() for c in lines[1].split("\t")), (c.strip() for c in lines[2].split("\t"))))
    for key in ("DataRate", "NumMarkers", "Units"):
        if not header.get(key):
            raise MarkerDataError(f"{source}: line 3: no {key} value in the header; the keys are {' '.join(_KEYS)}")
    try:
        rate, n_markers = float(header["DataRate"]), int(header["NumMarkers"])
    except ValueError:
        raise MarkerDataError(
            f"{source}: line 3: DataRate {header['DataRate']!r} or NumMarkers {header['NumMarkers']!r} is not a number"
        ) from None
    if not rate > 0:
        raise MarkerDataError(f"{source}: line 3: DataRate is {rate} Hz; write the capture rate, a positive number")
    scale = unit_scale(header["Units"], f"{source}: line 3, Units")
    labels = [c.strip() for c in lines[3].split("\t")[2:] if c.strip()]
    if len(labels) != n_markers:
        raise MarkerDataError(f"{source}: line 4 names {len(labels)} markers but NumMarkers is {n_markers}; make them agree")
    width = 2 + 3 * n_markers
    columns = ["Frame#", "Time"] + [f"{label} {axis}" for label in labels for axis in "XYZ"]
    rows, numbers = [], []
    for number, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        if any(c.strip() for c in cells[width:]):
            raise MarkerDataError(f"{source}: line {number}: {len(cells)} cells, more than the {width} the header announces")
        rows.append((cells + [""] * width)[:width])
        numbers.append(number)
    table = parse_numbers(rows, numbers, columns, source, required=(1,))
    check_frame_count(source, "NumFrames", header.get("NumFrames"), len(rows), allow_truncated)
    return checked(source, table[:, 1], table[:, 2:].reshape(len(rows), n_markers, 3) * scale, labels, rate)


def write_trc(path: str | os.PathLike[str], data: MarkerData, units: str = "mm") -> None:
    """Write a recording as a TRC file, coordinates to 9 significant digits, missing ones as empty cells.

    Args:
        path: The .trc file to write; replaced only once it is complete.
        data: The recording; labels may not contain tabs or line breaks.
        units: "mm" (the OpenSim habit), "cm" or "m".

    Raises:
        MarkerDataError: the data are invalid or the file cannot be written.
    """
    target = os.fspath(path)
    data = checked(target, data.times, data.markers, data.labels, data.rate)
    scale = unit_scale(units, f"{target}: units")
    bad = [label for label in data.labels if not label.strip() or any(c in label for c in "\t\r\n")]
    if bad:
        raise MarkerDataError(f"{target}: labels {bad} are empty or hold a tab or line break; rename them")
    n_frames, n_markers = data.markers.shape[:2]
    rate = repr(float(data.rate))
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{os.path.basename(target)}",
        "\t".join(_KEYS),
        "\t".join([rate, rate, str(n_frames), str(n_markers), units, rate, "1", str(n_frames)]),
        "\t".join(["Frame#", "Time"] + [f"{label}\t\t" for label in data.labels]).rstrip("\t"),
        "\t".join(["", ""] + [f"{axis}{j + 1}" for j in range(n_markers) for axis in "XYZ"]),
        "",
    ]
    values = data.markers.reshape(n_frames, 3 * n_markers) / scale
    with atomic_output(target) as tmp, open(tmp, "w", newline="\n") as f:
        f.write("\n".join(head) + "\n")
        for k, (t, row) in enumerate(zip(data.times.tolist(), values.tolist())):
            cells = ["" if math.isnan(v) else f"{v:.9g}" for v in row]
            f.write(f"{k + 1}\t{t!r}\t" + "\t".join(cells) + "\n")
