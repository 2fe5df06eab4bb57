"""C3D marker files, read and written with ezc3d.

ezc3d can spin forever on a truncated file and hang or crash (segfault) on a damaged parameter
section. So the reader first checks the 512-byte header against the file size itself, for a clear
message on the common cases, then lets ezc3d parse the file in a child process with a time limit:
a bad file costs an error, never the caller's process.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import tempfile

import ezc3d
import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData, atomic_output, checked, unit_scale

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
    first_frame=c3d["header"]["points"]["first_frame"],
)
"""

_SIGN_BYTE = {84: 15, 85: 13, 86: 12}  # header byte holding the sign of the scale: Intel, DEC (VAX float), MIPS


def read_c3d(path: str | os.PathLike[str], timeout_s: float | None = None) -> MarkerData:
    """Read the 3D points of a C3D file.

    Args:
        path: The .c3d file.
        timeout_s: Time limit in [s] for ezc3d to parse it; default 30 s plus 1 s per MB.

    Returns:
        The recording in [m] (POINT:UNITS honoured; none means mm), labels from POINT:LABELS, rate
        POINT:RATE in [Hz], times (first frame + k) / rate in [s]. A point with a negative residual,
        NaN or exactly (0, 0, 0) is missing (NaN).

    Raises:
        MarkerDataError: not a C3D file, truncated, damaged, no points or frames, a rate <= 0.
    """
    source = os.fspath(path)
    _check_header(source)
    raw = _parse_in_child(source, timeout_s)
    points, residuals = raw["points"], raw["residuals"]  # (3, M, T), (M, T)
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
    times = (int(raw["first_frame"]) + np.arange(markers.shape[0])) / rate
    return checked(source, times, markers, labels, rate)


def write_c3d(path: str | os.PathLike[str], data: MarkerData, units: str = "mm") -> None:
    """Write a recording as a C3D file of float points, missing markers flagged by residual -1.

    Args:
        path: The .c3d file to write; replaced only once it is complete.
        data: The recording; its times must be (k0 + k) / rate, as C3D stores only a rate and a first frame.
        units: POINT:UNITS of the file: "mm" (the C3D habit), "cm" or "m".

    Raises:
        MarkerDataError: the data are invalid or not evenly timed, or the file cannot be written.
    """
    target = os.fspath(path)
    data = checked(target, data.times, data.markers, data.labels, data.rate)
    scale = unit_scale(units, f"{target}: units")
    first_frame = int(round(data.times[0] * data.rate))
    lag_s = np.abs(data.times - (first_frame + np.arange(len(data))) / data.rate).max()
    if first_frame < 0 or lag_s > 0.01 / data.rate:
        raise MarkerDataError(
            f"{target}: C3D stores frames at a constant rate from a frame number >= 0, but these times "
            f"are {lag_s:.3g} s off that at {data.rate} Hz (or start before 0); resample, or write .csv or .npz"
        )
    missing = np.isnan(data.markers).any(axis=2)  # (T, M)
    points = np.ones((4, len(data.labels), len(data)))
    points[:3] = np.where(missing[..., None], 0.0, data.markers / scale).transpose(2, 1, 0)
    c3d = ezc3d.c3d()
    c3d["header"]["points"]["first_frame"] = first_frame
    c3d["parameters"]["POINT"]["RATE"]["value"] = [data.rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(data.labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {"residuals": np.where(missing.T, -1.0, 0.0)[None]}
    with atomic_output(target) as tmp:
        try:
            c3d.write(tmp)
        except (RuntimeError, TypeError, ValueError) as error:
            raise MarkerDataError(f"{target}: ezc3d could not write the file ({error})") from None


def _check_header(path: str) -> None:
    """Raise MarkerDataError unless the file's size covers what its C3D header announces."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(512)
        if size == 0:
            raise MarkerDataError(f"{path}: not a C3D file (the file is empty)")
        if len(head) < 2 or head[1] != 0x50:
            raise MarkerDataError(f"{path}: not a C3D file (byte 2 is not the C3D key 0x50)")
        if size < 512:
            raise MarkerDataError(f"{path}: truncated C3D file: only {size} bytes, less than the 512-byte header; re-export it")
        parameter_block = head[0]
        f.seek(max(parameter_block - 1, 0) * 512)
        parameter_head = f.read(4)
    if parameter_block < 2:
        raise MarkerDataError(f"{path}: not a C3D file (parameter section pointer {parameter_block}, expected >= 2)")
    if len(parameter_head) < 4:
        raise MarkerDataError(
            f"{path}: truncated C3D file: the header puts the parameters at byte {(parameter_block - 1) * 512} "
            f"but the file has only {size} bytes; re-export it"
        )
    processor = parameter_head[3]
    if processor not in _SIGN_BYTE:
        raise MarkerDataError(f"{path}: not a C3D file (processor type {processor}, expected 84 Intel, 85 DEC or 86 MIPS)")
    order = ">" if processor == 86 else "<"
    n_points, n_analog, first, last = struct.unpack(order + "4H", head[2:10])
    (data_block,) = struct.unpack(order + "H", head[16:18])
    word_bytes = 4 if head[_SIGN_BYTE[processor]] & 0x80 else 2  # negative scale: float data
    if n_points == 0:
        raise MarkerDataError(f"{path}: the C3D file holds no 3D points; export the markers too")
    if last == 0xFFFF:
        return  # the frame count overflows the header (it is in POINT:FRAMES); the child's time limit guards
    n_frames = last - first + 1
    if n_frames <= 0:
        raise MarkerDataError(f"{path}: the C3D file holds no frames (first frame {first}, last frame {last})")
    if data_block <= parameter_block:
        raise MarkerDataError(f"{path}: not a C3D file (data block {data_block} not after parameter block {parameter_block})")
    need = (data_block - 1) * 512 + n_frames * (4 * n_points + n_analog) * word_bytes
    if size < need:
        raise MarkerDataError(
            f"{path}: truncated C3D file: header announces {n_frames} frames of {n_points} points "
            f"({need} bytes) but the file has only {size} bytes; re-export it"
        )


def _parse_in_child(path: str, timeout_s: float | None) -> dict[str, np.ndarray]:
    """Parse the file with ezc3d in a child interpreter; return the arrays _CHILD saves."""
    if timeout_s is None:
        timeout_s = 30.0 + os.path.getsize(path) / 1e6
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "points.npz")
        try:
            done = subprocess.run(
                [sys.executable, "-c", _CHILD, path, out],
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
