"""The byte layout of a C3D file, checked without ezc3d: its header, numeric parameters and frame count.

What `c3d.read_c3d` checks of a file before ezc3d parses it (a truncated or damaged file gets a
clear message, not a hang), and the patch that makes ezc3d read every frame of a long one.

Recordings longer than 65,535 frames: the header's frame numbers and POINT:FRAMES are 16-bit, so
the real count goes in POINT:LONG_FRAMES (float, the Vicon convention) with the first and last frame
in TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (two 16-bit words each, low first). ezc3d 1.7.2 reads
neither: it takes the count from POINT:FRAMES (an INT, so at most 65,535; a float one is refused)
or else from the header, and reads to the end of the file only when the header's frame range is
empty (first > last + 1). So a long file gets that header (first frame word >= 3, last 0) with
POINT:FRAMES 0 and ends right after its last frame (see read_to_end); `c3d.read_c3d` takes the
count and first frame from the parameters and hands ezc3d such a patched copy of a long file
written otherwise.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from typing import NamedTuple

from ..errors import MarkerDataError

_SIGN_BYTE = {84: 15, 85: 13, 86: 12}  # header byte holding the sign of the scale: Intel, DEC (VAX float), MIPS
WORD = 0xFFFF  # the largest frame number or count a 16-bit header word or INT parameter holds
_PADDING_BYTES = 1024  # bytes a writer may leave after the last frame (ezc3d pads up to 512)


class _Param(NamedTuple):
    """A numeric C3D parameter: its type (1 byte, 2 INT, 4 float) and values, the first at file byte `offset`."""

    kind: int
    offset: int
    values: tuple[float, ...]  # the first two at most; INT words read unsigned


@dataclass(frozen=True)
class Layout:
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


def read_to_end(path: str, layout: Layout, n_frames: int) -> None:
    """Patch a C3D file in place so that ezc3d 1.7.2 reads all its `n_frames` frames, however many.

    ezc3d counts frames from POINT:FRAMES (16-bit) unless it is 0, else from the header; an empty header
    range (first frame word >= 3, last 0) makes it read to the end of the file. So: that header,
    POINT:FRAMES 0, and the file cut right after the last frame (ezc3d would read its padding as frames).
    """
    with open(path, "r+b") as f:
        f.seek(6)  # header words 4 and 5: first and last frame
        f.write(struct.pack(layout.order + "2H", min(max(layout.first, 3), WORD), 0))
        frames = layout.params.get(("POINT", "FRAMES"))
        if frames is not None and frames.kind in (1, 2):
            f.seek(frames.offset)
            f.write(bytes(frames.kind))
        f.truncate(layout.data_offset + n_frames * layout.frame_bytes)


def read_layout(path: str) -> Layout:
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
    return Layout(size, order, (data_block - 1) * 512, (4 * n_points + n_analog) * word_bytes, first, last, params)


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


def frame_count(path: str, layout: Layout) -> tuple[int, int]:
    """The first frame (0-based) and the number of frames of the file; MarkerDataError if the count cannot be trusted.

    The count is POINT:LONG_FRAMES, else (header overflowed) TRIAL:ACTUAL_END_FIELD - ACTUAL_START_FIELD + 1,
    else POINT:FRAMES, else the header's range; the first frame is TRIAL:ACTUAL_START_FIELD - 1 when the header
    overflowed, else the header's. See _check_count for what the file size must confirm.
    """
    start, end = _trial_frame(layout, "ACTUAL_START_FIELD"), _trial_frame(layout, "ACTUAL_END_FIELD")
    header_frames = layout.last + 1 if layout.first == 0 else layout.last - layout.first + 1
    overflowed = layout.last == WORD or layout.first == WORD or header_frames <= 0
    long_frames, frames = layout.number("POINT", "LONG_FRAMES"), layout.number("POINT", "FRAMES")
    if long_frames is not None:
        n_frames, source = long_frames, "POINT:LONG_FRAMES"
        if frames and n_frames < WORD and frames != n_frames:  # below the limit, both must agree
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


def _trial_frame(layout: Layout, name: str) -> int | None:
    """A TRIAL frame number stored as two 16-bit words (low, high), None if absent."""
    low, high = layout.number("TRIAL", name), layout.number("TRIAL", name, 1)
    return None if low is None else low + (high or 0) * 65536


def _check_count(path: str, layout: Layout, n_frames: int, source: str) -> None:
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
    if extra > _PADDING_BYTES and (n_frames >= WORD or extra // layout.frame_bytes >= WORD):
        raise MarkerDataError(
            f"{path}: {source} gives {n_frames} frames but the data section holds {layout.held()}: the count "
            "overflowed 16 bits or is wrong; re-export it with POINT:LONG_FRAMES, or as .trc or .csv"
        )


def ezc3d_frames(layout: Layout) -> int:
    """How many frames ezc3d 1.7.2 reads of the file: POINT:FRAMES if not 0, else the header's range, else to the end."""
    frames = layout.params.get(("POINT", "FRAMES"))
    declared = int(frames.values[0]) if frames is not None and frames.kind in (1, 2) and frames.values else 0
    if declared:
        return min(declared, layout.held())
    first = layout.first - 1 if layout.first else 0
    last = layout.last - 1 if layout.first and layout.last else layout.last
    return layout.held() if last < first - 1 else min(last - first + 1, layout.held())
