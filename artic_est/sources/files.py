"""Marker files of any supported format, chosen by extension, and a check of their length unit."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData
from .c3d import read_c3d, write_c3d
from .csvfile import read_csv, write_csv
from .npz import read_npz, write_npz
from .trc import read_trc, write_trc
from .tsv import read_tsv

_READERS: dict[str, Callable[..., MarkerData]] = {
    ".c3d": read_c3d, ".csv": read_csv, ".npz": read_npz, ".trc": read_trc, ".tsv": read_tsv,
}
_COUNTED = {".trc", ".tsv"}  # formats whose header announces a frame count (allow_truncated)
_WRITERS: dict[str, Callable[[str, MarkerData], None]] = {
    ".c3d": write_c3d, ".csv": write_csv, ".npz": write_npz, ".trc": write_trc,
}
# How to fix a file whose coordinates are in another unit than they are read in, per extension.
_FIX_UNIT = {".csv": "add a first line '# units: {unit}'", ".c3d": "set POINT:UNITS to {unit}", ".trc": "set Units to {unit} on line 3"}
_FIX_M = {".csv": "remove the '# units:' line", ".c3d": "set POINT:UNITS to m", ".trc": "set Units to m on line 3"}
_MAX_FRAMES_CHECKED = 200


def read_markers(path: str | os.PathLike[str], names: Sequence[str] | None = None, allow_truncated: bool = False) -> MarkerData:
    """Read a marker file (.c3d, .trc, .tsv, .csv, .npz), in [m].

    Args:
        path: The file; its extension chooses the format.
        names: The model's markers; when given, the columns are matched to them by label
            (see MarkerData.matched: absent ones NaN with a warning, extra ones dropped).
        allow_truncated: Read a TRC / TSV with fewer rows than its header announces (else refused).

    Returns:
        The recording, times (T,) in [s], markers (T, M, 3) in [m], NaN = missing.

    Raises:
        MarkerDataError: no such file, an unsupported extension, or a bad file (one line saying what to fix).
    """
    source = os.fspath(path)
    if not os.path.exists(source):
        raise MarkerDataError(f"{source}: no such file")
    if os.path.isdir(source):
        raise MarkerDataError(f"{source}: is a folder, not a marker file")
    extension = os.path.splitext(source)[1].lower()
    reader = _READERS.get(extension)
    if reader is None:
        raise MarkerDataError(f"{source}: unknown marker file type; supported: {', '.join(_READERS)}")
    try:
        data = reader(source, allow_truncated=allow_truncated) if extension in _COUNTED else reader(source)
    except OSError as error:
        raise MarkerDataError(f"{source}: cannot read ({error.strerror or error})") from None
    return data if names is None else data.matched(list(names), source=source)


def write_markers(path: str | os.PathLike[str], data: MarkerData) -> None:
    """Write a recording to a marker file (.c3d and .trc in mm, .csv and .npz in m).

    Nothing is left at `path` if writing fails: the file is written beside it, then moved in place.

    Raises:
        MarkerDataError: an unsupported extension, invalid data, or the file cannot be written.
    """
    target = os.fspath(path)
    extension = os.path.splitext(target)[1].lower()
    writer = _WRITERS.get(extension)
    if writer is None:
        what = "Qualisys TSV is read only" if extension == ".tsv" else "unknown marker file type"
        raise MarkerDataError(f"{target}: {what}; write one of {', '.join(_WRITERS)}")
    writer(target, data)


def check_visible(data: MarkerData, source: str) -> None:
    """Refuse a recording in which no marker of the model is seen in any frame (nothing to track or calibrate).

    Raises:
        MarkerDataError: naming the file, its frame and marker counts, and the likely fix.
    """
    if len(data) == 0 or np.isnan(data.markers).any(axis=2).all():
        raise MarkerDataError(
            f"{source}: none of the model's {data.markers.shape[1]} markers is seen in any of its {len(data)} frames; "
            "check that the file's labels are the config's marker names and that its columns hold numbers"
        )


def check_scale(data: MarkerData, model_size_m: float, source: str) -> None:
    """Refuse coordinates whose spread is implausible for the model: mm read as m, or m read as mm.

    The spread is the median over frames of the largest distance between two visible markers
    (frames with fewer than two are skipped; at most 200 evenly spaced frames are looked at).

    Args:
        data: The recording in [m], best matched to the model's markers first.
        model_size_m: The model's size in [m], e.g. the spread of its markers at the zero pose.
        source: The file name, for messages.

    Raises:
        MarkerDataError: the spread is above 20 x model_size_m or below model_size_m / 50.
        ValueError: model_size_m is not positive.
    """
    if not model_size_m > 0:
        raise ValueError(f"model_size_m: {model_size_m!r} is not a positive size in m")
    spans = []
    for k in np.unique(np.linspace(0, len(data) - 1, min(len(data), _MAX_FRAMES_CHECKED)).astype(int)):
        visible = data.markers[k][~np.isnan(data.markers[k]).any(axis=1)]  # (V, 3)
        if len(visible) >= 2:
            spans.append(np.linalg.norm(visible[:, None] - visible[None], axis=2).max())
    if not spans:
        return
    span = float(np.median(spans))
    extension = os.path.splitext(source)[1].lower()
    if span > 20 * model_size_m:
        unit = "mm" if span > 300 * model_size_m else "cm"  # the unit that brings the spread nearest the model's
        fix = f"the file is probably in {unit}: {_FIX_UNIT.get(extension, 'convert it to m').format(unit=unit)}"
    elif span < model_size_m / 50:
        fix = f"the file is probably in m but read as mm: {_FIX_M.get(extension, 'convert it to m')}"
    else:
        return
    raise MarkerDataError(f"{source}: marker coordinates span {span:.3g} m, implausible for a model of {model_size_m:.3g} m; {fix}")
