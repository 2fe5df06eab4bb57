"""C3D marker files, read and written with ezc3d.

ezc3d can spin forever on a truncated file and hang or crash (segfault) on a damaged parameter
section. So the reader first checks the 512-byte header and the frame count against the file size
itself, for a clear message on the common cases, then lets ezc3d parse the file in a child process
with a time limit: a bad file costs an error, never the caller's process.

Recordings longer than 65,535 frames: the header's frame numbers and POINT:FRAMES are 16-bit, so
the real count goes in POINT:LONG_FRAMES (float, the Vicon convention) with the first and last frame
in TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (two 16-bit words each, low first). ezc3d 1.7.2 reads
neither: it takes the count from POINT:FRAMES (an INT, so at most 65,535; a float one is refused)
or else from the header, and reads to the end of the file only when the header's frame range is
empty (first > last + 1). So a long file gets that header (first frame word >= 3, last 0) with
POINT:FRAMES 0 and ends right after its last frame (see _read_to_end); read_c3d takes the count and
first frame from the parameters and hands ezc3d such a patched copy of a long file written otherwise.
"""

from __future__ import annotations

import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import ezc3d
import numpy as np
import numpy.typing as npt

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
)
"""

_SIGN_BYTE = {84: 15, 85: 13, 86: 12}  # header byte holding the sign of the scale: Intel, DEC (VAX float), MIPS
_WORD = 0xFFFF  # the largest frame number or count a 16-bit header word or INT parameter holds
_MAX_FRAMES = 2**24  # the largest frame count a float POINT:LONG_FRAMES holds exactly
_PADDING_BYTES = 1024  # bytes a writer may leave after the last frame (ezc3d pads up to 512)


class _Param(NamedTuple):
    """A numeric C3D parameter: its type (1 byte, 2 INT, 4 float) and values, the first at file byte `offset`."""

    kind: int
    offset: int
    values: tuple[float, ...]  # the first two at most; INT words read unsigned


@dataclass(frozen=True)
class _Layout:
    """What read_c3d checks of a C3D file before ezc3d parses it: its header and numeric parameters."""

    size: int  # file size in [bytes]
    order: str  # struct byte order: "<" Intel and DEC, ">" MIPS
    data_offset: int  # file byte of the first frame
    frame_bytes: int  # bytes per frame: points and analog samples
    first: int  # header first-frame word, 1-based (0 from some writers)
    last: int  # header last-frame word
    params: dict[tuple[str, str], _Param]  # by (GROUP, NAME)

    def held(self) -> int:
        """Whole frames between the data start and the end of the file (padding included)."""
        return max(self.size - self.data_offset, 0) // self.frame_bytes

    def number(self, group: str, name: str, index: int = 0) -> int | None:
        """Value `index` of a numeric parameter as an integer, None if absent."""
        param = self.params.get((group, name))
        if param is None or len(param.values) <= index:
            return None
        return int(param.values[index])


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
    layout = _layout(source)
    first_frame, n_frames = _frame_count(source, layout)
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
    (see _read_to_end), so that ezc3d and read_c3d read every frame.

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
    c3d["header"]["points"]["first_frame"] = min(first_frame, _WORD - 1)  # the real one is in TRIAL if it is more
    c3d["parameters"]["POINT"]["RATE"]["value"] = [data.rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(data.labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    for name, value in (point_parameters or {}).items():
        if len(value):
            c3d.add_parameter("POINT", name, [str(v) for v in value])
    if first_frame + len(data) > _WORD:
        _add_long_count(c3d, first_frame, len(data))
    c3d["data"]["points"] = values
    c3d["data"]["meta_points"] = {"residuals": np.where(missing.T, -1.0, 0.0)[None]}
    with atomic_output(target) as tmp:
        try:
            c3d.write(tmp)
        except (RuntimeError, TypeError, ValueError) as error:
            raise MarkerDataError(f"{target}: ezc3d could not write the file ({error})") from None
        if len(data) > _WORD:
            _read_to_end(tmp, _layout(tmp), len(data))


def _add_long_count(c3d: ezc3d.c3d, first_frame: int, n_frames: int) -> None:
    """Store a frame count and range that the 16-bit header cannot hold: POINT:LONG_FRAMES (float) and
    TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD, the 1-based first and last frame as two 16-bit words, low first."""

    def param(kind: int, value: list[float], description: str) -> dict[str, object]:
        return {"type": kind, "description": description, "is_locked": False, "value": value}

    def words(frame: int) -> list[float]:
        return [frame & _WORD, frame >> 16]

    c3d["parameters"]["POINT"]["LONG_FRAMES"] = param(ezc3d.ezc3d.FLOAT, [float(n_frames)], "Number of frames")
    c3d["parameters"]["TRIAL"] = {
        "__METADATA__": {"DESCRIPTION": "Frame range beyond 16 bits", "IS_LOCKED": False},
        "ACTUAL_START_FIELD": param(ezc3d.ezc3d.INT, words(first_frame + 1), "First frame, 1-based, low and high word"),
        "ACTUAL_END_FIELD": param(ezc3d.ezc3d.INT, words(first_frame + n_frames), "Last frame, 1-based, low and high word"),
    }


def _read_to_end(path: str, layout: _Layout, n_frames: int) -> None:
    """Patch a C3D file in place so that ezc3d 1.7.2 reads all its `n_frames` frames, however many.

    ezc3d counts frames from POINT:FRAMES (16-bit) unless it is 0, else from the header; an empty header
    range (first frame word >= 3, last 0) makes it read to the end of the file. So: that header,
    POINT:FRAMES 0, and the file cut right after the last frame (ezc3d would read its padding as frames).
    """
    with open(path, "r+b") as f:
        f.seek(6)  # header words 4 and 5: first and last frame
        f.write(struct.pack(layout.order + "2H", min(max(layout.first, 3), _WORD), 0))
        frames = layout.params.get(("POINT", "FRAMES"))
        if frames is not None and frames.kind in (1, 2):
            f.seek(frames.offset)
            f.write(bytes(frames.kind))
        f.truncate(layout.data_offset + n_frames * layout.frame_bytes)


def _layout(path: str) -> _Layout:
    """The header and numeric parameters of a C3D file; MarkerDataError unless it looks like one."""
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
        section = f.read(4)
        if parameter_block < 2:
            raise MarkerDataError(f"{path}: not a C3D file (parameter section pointer {parameter_block}, expected >= 2)")
        if len(section) < 4:
            raise MarkerDataError(
                f"{path}: truncated C3D file: the header puts the parameters at byte {(parameter_block - 1) * 512} "
                f"but the file has only {size} bytes; re-export it"
            )
        processor = section[3]
        if processor not in _SIGN_BYTE:
            raise MarkerDataError(f"{path}: not a C3D file (processor type {processor}, expected 84 Intel, 85 DEC or 86 MIPS)")
        order = ">" if processor == 86 else "<"
        n_points, n_analog, first, last = struct.unpack(order + "4H", head[2:10])
        (data_block,) = struct.unpack(order + "H", head[16:18])
        if n_points == 0:
            raise MarkerDataError(f"{path}: the C3D file holds no 3D points; export the markers too")
        if data_block <= parameter_block:
            raise MarkerDataError(f"{path}: not a C3D file (data block {data_block} not after parameter block {parameter_block})")
        section += f.read(min(data_block - parameter_block, 255) * 512 - 4)  # a C3D has at most 255 parameter blocks
    word_bytes = 4 if head[_SIGN_BYTE[processor]] & 0x80 else 2  # negative scale: float data
    params = _parameters(section, (parameter_block - 1) * 512, order, dec=processor == 85)
    return _Layout(size, order, (data_block - 1) * 512, (4 * n_points + n_analog) * word_bytes, first, last, params)


def _parameters(section: bytes, base: int, order: str, dec: bool) -> dict[tuple[str, str], _Param]:
    """The numeric parameters of a parameter section that starts at file byte `base`, by (GROUP, NAME).

    Follows the records' links; stops quietly at a damaged record (ezc3d then judges the file).
    """
    groups: dict[int, str] = {}
    found: dict[tuple[int, str], _Param] = {}
    pos = 4  # after the section's 4-byte head
    while pos + 4 <= len(section):
        n_chars, group = struct.unpack_from("bb", section, pos)
        name_end = pos + 2 + abs(n_chars)
        if n_chars == 0 or name_end + 2 > len(section):
            break
        name = section[pos + 2 : name_end].decode("latin-1").upper()
        (link,) = struct.unpack_from(order + "H", section, name_end)
        if group < 0:
            groups[-group] = name
        elif group > 0 and (param := _parameter(section, name_end + 2, base, order, dec)) is not None:
            found[(group, name)] = param
        if link == 0:
            break
        pos = name_end + link  # always forward: link >= 1
    return {(groups.get(group, ""), name): param for (group, name), param in found.items()}


def _parameter(section: bytes, at: int, base: int, order: str, dec: bool) -> _Param | None:
    """The numeric parameter whose type byte is at `at`; None for text or a record cut short."""
    if at + 2 > len(section):
        return None
    kind, n_dims = struct.unpack_from("bB", section, at)
    start = at + 2 + n_dims
    count = math.prod(section[at + 2 : start]) if n_dims else 1
    if kind not in (1, 2, 4) or start + count * kind > len(section):
        return None
    values = []
    for i in range(min(count, 2)):
        word = section[start + i * kind : start + (i + 1) * kind]
        if kind == 4 and dec:  # DEC (VAX) float: swapped 16-bit halves, 4 times the IEEE value
            values.append(struct.unpack("<f", word[2:] + word[:2])[0] / 4)
        else:
            values.append(struct.unpack(order + {1: "B", 2: "H", 4: "f"}[kind], word)[0])
    return _Param(kind, base + start, tuple(values))


def _frame_count(path: str, layout: _Layout) -> tuple[int, int]:
    """The first frame (0-based) and the number of frames of the file; MarkerDataError if the count cannot be trusted.

    The count is POINT:LONG_FRAMES, else (header overflowed) TRIAL:ACTUAL_END_FIELD - ACTUAL_START_FIELD + 1,
    else POINT:FRAMES, else the header's range; the first frame is TRIAL:ACTUAL_START_FIELD - 1 when the header
    overflowed, else the header's. See _check_count for what the file size must confirm.
    """
    start, end = _trial_frame(layout, "ACTUAL_START_FIELD"), _trial_frame(layout, "ACTUAL_END_FIELD")
    header_frames = layout.last + 1 if layout.first == 0 else layout.last - layout.first + 1
    overflowed = layout.last == _WORD or layout.first == _WORD or header_frames <= 0
    long_frames, frames = layout.number("POINT", "LONG_FRAMES"), layout.number("POINT", "FRAMES")
    if long_frames is not None:
        n_frames, source = long_frames, "POINT:LONG_FRAMES"
        if frames and n_frames < _WORD and frames != n_frames:  # below the limit, both must agree
            raise MarkerDataError(
                f"{path}: POINT:FRAMES says {frames} frames but POINT:LONG_FRAMES {n_frames}; the frame count "
                "cannot be trusted; re-export it"
            )
    elif overflowed and start is not None and end is not None:
        n_frames, source = end - start + 1, "TRIAL:ACTUAL_START_FIELD/ACTUAL_END_FIELD"
    elif frames:
        n_frames, source = frames, "POINT:FRAMES"
    else:
        n_frames, source = header_frames, f"the header (first frame {layout.first}, last frame {layout.last})"
    _check_count(path, layout, n_frames, source)
    first = start - 1 if overflowed and start else max(layout.first - 1, 0)
    return first, n_frames


def _trial_frame(layout: _Layout, name: str) -> int | None:
    """A TRIAL frame number stored as two 16-bit words (low, high), None if absent."""
    low, high = layout.number("TRIAL", name), layout.number("TRIAL", name, 1)
    return None if low is None else low + (high or 0) * 65536


def _check_count(path: str, layout: _Layout, n_frames: int, source: str) -> None:
    """Raise MarkerDataError unless the file holds `n_frames` frames (as `source` says) and, if the count is
    at the 16-bit limit or 65,535 frames short of the data, no more."""
    if n_frames <= 0:
        raise MarkerDataError(f"{path}: the C3D file holds no frames ({source} gives {n_frames}); re-export it")
    need = layout.data_offset + n_frames * layout.frame_bytes
    if layout.size < need:
        raise MarkerDataError(
            f"{path}: truncated C3D file: {source} announces {n_frames} frames ({need} bytes) "
            f"but the file has only {layout.size} bytes; re-export it"
        )
    extra = layout.size - need
    if extra > _PADDING_BYTES and (n_frames >= _WORD or extra // layout.frame_bytes >= _WORD):
        raise MarkerDataError(
            f"{path}: {source} gives {n_frames} frames but the data section holds {layout.held()}: the count "
            "overflowed 16 bits or is wrong; re-export it with POINT:LONG_FRAMES, or as .trc or .csv"
        )


def _ezc3d_frames(layout: _Layout) -> int:
    """How many frames ezc3d 1.7.2 reads of the file: POINT:FRAMES if not 0, else the header's range, else to the end."""
    frames = layout.params.get(("POINT", "FRAMES"))
    declared = int(frames.values[0]) if frames is not None and frames.kind in (1, 2) and frames.values else 0
    if declared:
        return min(declared, layout.held())
    first = layout.first - 1 if layout.first else 0
    last = layout.last - 1 if layout.first and layout.last else layout.last
    return layout.held() if last < first - 1 else min(last - first + 1, layout.held())


def _parse_in_child(path: str, timeout_s: float | None, layout: _Layout, n_frames: int) -> dict[str, np.ndarray]:
    """Parse the file with ezc3d in a child interpreter; return the arrays _CHILD saves.

    If ezc3d would not read exactly `n_frames` frames of it (a long file from another writer), it reads a
    copy patched by _read_to_end instead.
    """
    if timeout_s is None:
        timeout_s = 30.0 + os.path.getsize(path) / 1e6
    with tempfile.TemporaryDirectory() as folder:
        target = path
        if _ezc3d_frames(layout) != n_frames:
            target = os.path.join(folder, "frames.c3d")
            try:
                shutil.copyfile(path, target)
            except OSError as error:
                raise MarkerDataError(f"{path}: cannot copy the file for ezc3d to read all {n_frames} frames ({error})") from None
            _read_to_end(target, layout, n_frames)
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
