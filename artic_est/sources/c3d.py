"""C3D marker files, read and written with ezc3d.

ezc3d can spin forever on a truncated file and hang or crash (segfault) on a damaged parameter
section. So the reader first checks the 512-byte header and the frame count against the file size
itself, for a clear message on the common cases, then lets ezc3d parse the file in a child process
with a time limit: a bad file costs an error, never the caller's process.

Recordings longer than 65,535 frames, which the header and POINT:FRAMES cannot count, are written
and read with POINT:LONG_FRAMES and TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (`c3d_layout` says
how, and how ezc3d is made to read them).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence

import ezc3d
import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import MarkerData, atomic_output, checked, unit_scale
from .c3d_layout import WORD, Layout, ezc3d_frames, frame_count, read_layout, read_to_end

# Runs in a child interpreter: parse with ezc3d, save what read_c3d needs to the .npz named by argv[2].
_CHILD = """
import sys
import ezc3d
import numpy as np
try:
    c3d = ezc3d.c3d(sys.argv[1])
except Exception as error:
    sys.exit(f"ezc3d: {error}")
point = c3d["parameters"]["POINT"]
keys = ["LABELS"] + [f"LABELS{i}" for i in range(2, 100)]
labels = [str(label) for key in keys if key in point for label in point[key]["value"]]
rate = point["RATE"]["value"] if "RATE" in point else []
np.savez(
    sys.argv[2],
    points=c3d["data"]["points"][:3],
    residuals=c3d["data"]["meta_points"]["residuals"][0],
    labels=np.array(labels, dtype=str),
    units=" ".join(point["UNITS"]["value"]) if "UNITS" in point else "",
    rate=float(rate[0]) if len(rate) else c3d["header"]["points"]["frame_rate"],
)
"""
_MAX_FRAMES = 2**24  # the largest frame count a float POINT:LONG_FRAMES holds exactly


def read_c3d(path: str | os.PathLike[str], timeout_s: float | None = None) -> MarkerData:
    """Read the 3D points of a C3D file, however many frames it holds.

    Args:
        path: The .c3d file.
        timeout_s: Time limit in [s] for ezc3d to parse it; default 30 s plus 1 s per MB.

    Returns:
        The recording in [m] (POINT:UNITS honoured; none means mm), labels from POINT:LABELS, rate
        POINT:RATE in [Hz], times (first frame + k) / rate in [s]. The frame count is POINT:LONG_FRAMES
        when present, else POINT:FRAMES or the header; the first frame comes from TRIAL:ACTUAL_START_FIELD
        when the header cannot hold it. A point with a negative residual, NaN or exactly (0, 0, 0) is
        missing (NaN).

    Raises:
        MarkerDataError: not a C3D file, truncated, damaged, no points or frames, a frame count that the
            file size contradicts (never silently cut), a rate <= 0.
    """
    source = os.fspath(path)
    layout = read_layout(source)
    first_frame, n_frames = frame_count(source, layout)
    raw = _parse_in_child(source, timeout_s, layout, n_frames)
    points, residuals = raw["points"], raw["residuals"]  # (3, M, T), (M, T)
    if points.shape[2] != n_frames:
        raise MarkerDataError(f"{source}: ezc3d read {points.shape[2]} of the file's {n_frames} frames; re-export it")
    n_points = points.shape[1]
    labels = [str(label) for label in raw["labels"][:n_points]]
    labels += [f"point{j + 1}" for j in range(len(labels), n_points)]
    units = str(raw["units"]).strip()
    if not units:
        print(f"warning: {source}: no POINT:UNITS, assuming mm", file=sys.stderr)
    scale = unit_scale(units or "mm", f"{source}: POINT:UNITS")
    rate = float(raw["rate"])
    if not rate > 0:
        raise MarkerDataError(f"{source}: POINT:RATE is {rate} Hz; a C3D file needs a positive frame rate; re-export it")
    markers = points.transpose(2, 1, 0) * scale  # (T, M, 3) m
    missing = (residuals.T < 0) | np.isnan(markers).any(axis=2) | (markers == 0).all(axis=2)
    markers[missing] = np.nan
    times = (first_frame + np.arange(n_frames)) / rate
    return checked(source, times, markers, labels, rate)


def write_c3d(path: str | os.PathLike[str], data: MarkerData, units: str = "mm") -> None:
    """Write a recording as a C3D file of float points, missing markers flagged by residual -1.

    Beyond frame 65,535 the count and range go in POINT:LONG_FRAMES and TRIAL:ACTUAL_START_FIELD /
    ACTUAL_END_FIELD, and a file of more than 65,535 frames gets the header ezc3d reads to the end
    (see read_to_end), so that ezc3d and read_c3d read every frame.

    Args:
        path: The .c3d file to write; replaced only once it is complete.
        data: The recording, at most 2**24 frames; its times must be (k0 + k) / rate, as C3D stores only
            a rate and a first frame.
        units: POINT:UNITS of the file: "mm" (the C3D habit), "cm" or "m".

    Raises:
        MarkerDataError: the data are invalid, not evenly timed or too long, or the file cannot be written.
    """
    scale = unit_scale(units, f"{os.fspath(path)}: units")
    write_c3d_points(path, data.times, data.markers / scale, data.labels, data.rate, units)


def write_c3d_points(
    path: str | os.PathLike[str],
    times: npt.ArrayLike,
    points: npt.ArrayLike,
    labels: Sequence[str],
    rate: float,
    units: str = "mm",
    point_parameters: Mapping[str, Sequence[str]] | None = None,
) -> None:
    """Write points already in the file's units as a C3D file (what `write_c3d` does, for any kind of point).

    Args:
        path: The .c3d file to write; replaced only once it is complete.
        times: (T,) [s], (k0 + k) / rate; T at most 2**24.
        points: (T, P, 3) values as the file holds them (markers in `units`, angles in [deg], ...);
            NaN = invalid (residual -1).
        labels: P distinct point names (POINT:LABELS).
        rate: Frame rate [Hz] (POINT:RATE).
        units: POINT:UNITS: "mm", "cm" or "m".
        point_parameters: More POINT string parameters, e.g. {"ANGLES": [...], "ANGLE_UNITS": ["deg"]}
            (Vicon's point types); empty lists are left out.

    Raises:
        MarkerDataError: as `write_c3d`.
    """
    target = os.fspath(path)
    data = checked(target, times, points, labels, rate)
    unit_scale(units, f"{target}: units")
    first_frame = int(round(data.times[0] * data.rate))
    lag_s = np.abs(data.times - (first_frame + np.arange(len(data))) / data.rate).max()
    if first_frame < 0 or lag_s > 0.01 / data.rate:
        raise MarkerDataError(
            f"{target}: C3D stores frames at a constant rate from a frame number >= 0, but these times "
            f"are {lag_s:.3g} s off that at {data.rate} Hz (or start before 0); resample, or write .csv or .npz"
        )
    if len(data) > _MAX_FRAMES or first_frame + len(data) > 2**32 - 1:
        raise MarkerDataError(
            f"{target}: {len(data)} frames from frame {first_frame} is beyond what C3D counts exactly "
            f"({_MAX_FRAMES} frames, frame numbers below 2**32); split the recording, shift its times to start near 0, or write .npz"
        )
    missing = np.any(np.isnan(data.markers), axis=2)  # (T, P)
    values = np.ones((4, len(data.labels), len(data)))
    values[:3] = np.where(missing[..., None], 0.0, data.markers).transpose(2, 1, 0)
    c3d = ezc3d.c3d()
    c3d["header"]["points"]["first_frame"] = min(first_frame, WORD - 1)  # the real one is in TRIAL if it is more
    c3d["parameters"]["POINT"]["RATE"]["value"] = [data.rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(data.labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    for name, value in (point_parameters or {}).items():
        if len(value):
            c3d.add_parameter("POINT", name, [str(v) for v in value])
    if first_frame + len(data) > WORD:
        _add_long_count(c3d, first_frame, len(data))
    c3d["data"]["points"] = values
    c3d["data"]["meta_points"] = {"residuals": np.where(missing.T, -1.0, 0.0)[None]}
    with atomic_output(target) as tmp:
        try:
            c3d.write(tmp)
        except (RuntimeError, TypeError, ValueError) as error:
            raise MarkerDataError(f"{target}: ezc3d could not write the file ({error})") from None
        if len(data) > WORD:
            read_to_end(tmp, read_layout(tmp), len(data))


def _add_long_count(c3d: ezc3d.c3d, first_frame: int, n_frames: int) -> None:
    """Store a frame count and range that the 16-bit header cannot hold: POINT:LONG_FRAMES (float) and
    TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD, the 1-based first and last frame as two 16-bit words, low first."""

    def param(kind: int, value: list[float], description: str) -> dict[str, object]:
        return {"type": kind, "description": description, "is_locked": False, "value": value}

    def words(frame: int) -> list[float]:
        return [frame & WORD, frame >> 16]

    c3d["parameters"]["POINT"]["LONG_FRAMES"] = param(ezc3d.ezc3d.FLOAT, [float(n_frames)], "Number of frames")
    c3d["parameters"]["TRIAL"] = {
        "__METADATA__": {"DESCRIPTION": "Frame range beyond 16 bits", "IS_LOCKED": False},
        "ACTUAL_START_FIELD": param(ezc3d.ezc3d.INT, words(first_frame + 1), "First frame, 1-based, low and high word"),
        "ACTUAL_END_FIELD": param(ezc3d.ezc3d.INT, words(first_frame + n_frames), "Last frame, 1-based, low and high word"),
    }


def _parse_in_child(path: str, timeout_s: float | None, layout: Layout, n_frames: int) -> dict[str, np.ndarray]:
    """Parse the file with ezc3d in a child interpreter; return the arrays _CHILD saves.

    If ezc3d would not read exactly `n_frames` frames of it (a long file from another writer), it reads a
    copy patched by read_to_end instead.
    """
    if timeout_s is None:
        timeout_s = 30.0 + os.path.getsize(path) / 1e6
    with tempfile.TemporaryDirectory() as folder:
        target = path
        if ezc3d_frames(layout) != n_frames:
            target = os.path.join(folder, "frames.c3d")
            try:
                shutil.copyfile(path, target)
            except OSError as error:
                raise MarkerDataError(f"{path}: cannot copy the file for ezc3d to read all {n_frames} frames ({error})") from None
            read_to_end(target, layout, n_frames)
        out = os.path.join(folder, "points.npz")
        try:
            done = subprocess.run(
                [sys.executable, "-c", _CHILD, target, out],
                capture_output=True, text=True, errors="replace", timeout=timeout_s,
            )
        except subprocess.TimeoutExpired:
            raise MarkerDataError(
                f"{path}: ezc3d did not finish reading the file in {timeout_s:.0f} s; it is probably damaged; re-export it"
            ) from None
        if done.returncode != 0:
            lines = [line.strip() for line in done.stderr.splitlines() if line.strip()]
            reason = f"ezc3d crashed with signal {-done.returncode}" if done.returncode < 0 else " ".join(lines[-1:])
            raise MarkerDataError(f"{path}: not a readable C3D file ({reason or 'ezc3d failed'}); re-export it")
        with np.load(out, allow_pickle=False) as raw:
            return {key: raw[key] for key in raw.files}
