"""The one interface every marker source has: timestamps and (M, 3) frames in metres, NaN = missing."""

from __future__ import annotations

import contextlib
import os
import secrets
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError


@dataclass(frozen=True)
class MarkerData:
    """A recording held in memory.

    Attributes:
        times: Timestamps of shape (T,) in [s], non-decreasing.
        markers: Positions of shape (T, M, 3) in [m]; NaN where a marker is missing.
        labels: The M marker names, in column order.
        rate: Nominal frame rate in [Hz].
    """

    times: npt.NDArray[np.float64]
    markers: npt.NDArray[np.float64]
    labels: tuple[str, ...]
    rate: float

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float)
        markers = np.asarray(self.markers, dtype=float)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "markers", markers)
        object.__setattr__(self, "labels", tuple(self.labels))
        validate_markers(times, markers, len(self.labels))
        if not np.isfinite(self.rate) or self.rate <= 0:
            raise MarkerDataError(f"rate: {self.rate!r} Hz is not a positive number; give the capture rate in Hz")

    def __len__(self) -> int:
        return len(self.times)

    def __iter__(self) -> Iterator[tuple[float, npt.NDArray[np.float64]]]:
        return zip(self.times.tolist(), self.markers)

    def head(self, seconds: float) -> MarkerData:
        """The frames of the first `seconds` [s] of the recording."""
        n = int(np.searchsorted(self.times, self.times[0] + seconds, side="right")) if len(self.times) else 0
        return MarkerData(self.times[:n], self.markers[:n], self.labels, self.rate)

    def matched(self, names: Sequence[str], source: str = "markers") -> MarkerData:
        """Reorder the columns to `names` (the model's markers), matching by label (`label_columns`).

        A name absent from the data becomes an all-NaN column with a warning; labels the model
        does not know are dropped with a notice; no label in common is an error.
        """
        columns = label_columns(self.labels, names, source, "file")
        out = np.full((len(self.times), len(names), 3), np.nan)
        for j, column in enumerate(columns):
            if column >= 0:
                out[:, j] = self.markers[:, column]
        return MarkerData(self.times, out, tuple(names), self.rate)


def label_columns(
    found: Sequence[str], names: Sequence[str], where: str, holder: str, fix: str = "rename the labels or the model's markers"
) -> list[int]:
    """The column of each model marker of `names` among the labels `found` (the first of a repeated one; -1: absent).

    A model marker absent gets a warning on stderr (it will be missing), labels the model does not
    use a notice, and no label in common is a one-line MarkerDataError naming both lists.

    Args:
        found: The source's labels, in its column order.
        names: The model's marker names.
        where: The file or URL (e.g. "url udp://..."), first in every message.
        holder: What holds the labels, for the error ("file", "stream", "QTM").
        fix: The error's advice.
    """
    index: dict[str, int] = {}
    for i, label in enumerate(found):
        index.setdefault(label, i)
    columns = [index.get(name, -1) for name in names]
    if all(column < 0 for column in columns):
        raise MarkerDataError(
            f"{where}: no marker label in common with the model; {holder} has {list(found)[:12]}, "
            f"model expects {list(names)}; {fix}"
        )
    missing = [name for name, column in zip(names, columns) if column < 0]
    extra = [label for label in found if label not in set(names)]
    if missing:
        print(f"warning: {where}: model markers absent from the data, treated as missing: {missing}", file=sys.stderr)
    if extra:
        print(f"notice: {where}: ignoring labels the model does not use: {extra}", file=sys.stderr)
    return columns


def check_idle_timeout(timeout: float) -> None:
    """A live source's idle timeout [s] must be > 0 (one-line MarkerDataError)."""
    if not timeout > 0:
        raise MarkerDataError(f"timeout: {timeout} s is not > 0; give the idle time that ends the stream in s")


def validate_markers(times: np.ndarray, markers: np.ndarray, n_labels: int | None = None) -> None:
    """Raise MarkerDataError unless times is (T,) finite non-decreasing and markers (T, M, 3) without inf."""
    if times.ndim != 1:
        raise MarkerDataError(f"times: shape {times.shape} is not (T,); give one timestamp per frame in s")
    if markers.ndim != 3 or markers.shape[2] != 3 or markers.shape[0] != times.shape[0]:
        raise MarkerDataError(
            f"markers: shape {markers.shape} is not (T={times.shape[0]}, M, 3); give one (M, 3) frame per timestamp"
        )
    if n_labels is not None and markers.shape[1] != n_labels:
        raise MarkerDataError(f"markers: {markers.shape[1]} columns but {n_labels} labels; give one label per marker")
    if not np.all(np.isfinite(times)):
        raise MarkerDataError("times: contains NaN or inf; every frame needs a finite timestamp in s")
    if np.any(np.diff(times) < 0):
        k = int(np.argmax(np.diff(times) < 0)) + 1
        raise MarkerDataError(f"times: goes backwards at frame {k} ({times[k - 1]} s -> {times[k]} s); sort the frames")
    if np.any(np.isinf(markers)):
        raise MarkerDataError("markers: contains inf; write NaN for a missing marker")


class MarkerSource(Protocol):
    """Anything that yields (time [s], markers (M, 3) [m]) frames, with `rate` [Hz] and `labels`."""

    rate: float
    labels: tuple[str, ...]

    def __iter__(self) -> Iterator[tuple[float, npt.NDArray[np.float64]]]: ...


# Helpers shared by the file readers and writers (c3d.py, trc.py, tsv.py, csvfile.py, npz.py).

UNIT_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
"""Length units a marker file may declare, and their size in [m]."""


def unit_scale(units: str, where: str) -> float:
    """Size in [m] of one `units` ("mm", "cm" or "m"); `where` names the file and field for the error."""
    scale = UNIT_TO_M.get(units.strip().lower())
    if scale is None:
        raise MarkerDataError(f"{where}: unknown length unit {units!r}; write one of {sorted(UNIT_TO_M)}")
    return scale


def estimate_rate(times: npt.NDArray[np.float64], source: str) -> float:
    """Frame rate in [Hz] from timestamps of shape (T,) in [s]: one over the median frame interval."""
    if len(times) < 2:
        raise MarkerDataError(f"{source}: cannot tell the frame rate from {len(times)} frame(s); store the rate or more frames")
    dt = float(np.median(np.diff(times)))
    if not dt > 0:
        raise MarkerDataError(f"{source}: the timestamps do not advance (median interval {dt} s); give one time per frame in s")
    return 1.0 / dt


def checked(source: str, times: npt.ArrayLike, markers: npt.ArrayLike, labels: Sequence[str], rate: float) -> MarkerData:
    """Build a MarkerData from what a file holds, or raise MarkerDataError prefixed with `source`.

    Args:
        source: The file name, for messages.
        times: Timestamps of shape (T,) in [s], T >= 1.
        markers: Positions of shape (T, M, 3) in [m], M >= 1, NaN = missing.
        labels: M distinct marker names.
        rate: Frame rate in [Hz].

    Returns:
        The recording; a marker with any NaN coordinate is NaN in all three.

    Raises:
        MarkerDataError: duplicate labels, no frames or markers, or what validate_markers refuses.
    """
    labels = [str(label) for label in labels]
    seen: dict[str, int] = {}
    for j, label in enumerate(labels):
        if label in seen:
            raise MarkerDataError(f"{source}: marker label {label!r} appears twice (markers {seen[label] + 1} and {j + 1}); rename one")
        seen[label] = j
    try:
        markers = np.array(markers, dtype=float)  # a copy, completed below
        if markers.ndim == 3:
            markers[np.isnan(markers).any(axis=2)] = np.nan
        data = MarkerData(np.asarray(times, dtype=float), markers, tuple(labels), float(rate))
    except (MarkerDataError, TypeError, ValueError) as error:
        raise MarkerDataError(f"{source}: {error}") from None
    if len(data) == 0:
        raise MarkerDataError(f"{source}: no frames; the recording is empty")
    if not labels:
        raise MarkerDataError(f"{source}: no markers; the recording holds no 3D points")
    return data


def check_frame_count(source: str, key: str, announced: str | None, rows: int, allow_truncated: bool) -> None:
    """A header's frame count against the rows read: fewer rows is a truncated file, refused unless `allow_truncated`.

    More rows than announced (a header not updated after editing) is read with a warning.

    Raises:
        MarkerDataError: fewer rows than the header announces, naming both counts and the fix.
    """
    if announced is None or announced.strip() == str(rows):
        return
    try:
        expected = int(announced)
    except ValueError:
        print(f"warning: {source}: {key} is {announced!r}, not a frame count; read {rows} rows", file=sys.stderr)
        return
    if expected > rows and not allow_truncated:
        raise MarkerDataError(
            f"{source}: {key} is {expected} but the file has {rows} rows: it looks truncated; "
            f"export it again, or pass `allow_truncated` to read the {rows} rows"
        )
    print(f"warning: {source}: {key} is {expected} but the file has {rows} rows", file=sys.stderr)


def parse_numbers(
    rows: Sequence[Sequence[str]], line_numbers: Sequence[int], columns: Sequence[str], source: str, required: Sequence[int] = ()
) -> npt.NDArray[np.float64]:
    """Parse text cells into floats; an empty cell or "nan" is NaN.

    Args:
        rows: R >= 1 rows of exactly C cells each.
        line_numbers: The 1-based line of each row in the file, for messages.
        columns: The C column names, for messages.
        source: The file name, for messages.
        required: Columns that may not be empty or NaN (e.g. the time).

    Returns:
        Array of shape (R, C).

    Raises:
        MarkerDataError: naming the line and column of a cell that is not a finite number, or empty where required.
    """
    if not rows:
        raise MarkerDataError(f"{source}: no data rows; the file holds no frames")

    def where(r: int, c: int) -> str:
        return f"{source}: line {line_numbers[r]}, column {c + 1} {columns[c]!r}"

    def number(cell: str, r: int, c: int) -> float:
        try:
            return float(cell) if cell.strip() else float("nan")
        except ValueError:
            raise MarkerDataError(f"{where(r, c)}: {cell!r} is not a number; leave the cell empty for a missing marker") from None

    try:
        table = np.array([[cell if cell.strip() else "nan" for cell in row] for row in rows], dtype=float)
    except ValueError:  # find the culprit cell, one at a time
        table = np.array([[number(cell, r, c) for c, cell in enumerate(row)] for r, row in enumerate(rows)])
    bad = np.isinf(table)
    bad[:, list(required)] |= np.isnan(table[:, list(required)])
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        if np.isinf(table[r, c]):
            raise MarkerDataError(f"{where(r, c)}: {rows[r][c]!r} is infinite; leave the cell empty for a missing marker")
        raise MarkerDataError(f"{where(r, c)}: no value; every row needs one here")
    return table


def read_text(path: str) -> str:
    """The text of a file, UTF-8 (with or without BOM) or else Latin-1."""
    with open(path, "rb") as f:
        raw = f.read()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[str]:
    """Yield a temporary file name beside `path`; move it onto `path` on success, delete it on failure.

    The temporary name keeps the extension (ezc3d appends ".c3d" otherwise), so a crash never leaves
    a partial `path`.
    """
    folder, name = os.path.split(os.path.abspath(path))
    if os.path.isdir(path):
        raise MarkerDataError(f"{path}: is a folder; give a file name to write")
    if not os.path.isdir(folder):
        raise MarkerDataError(f"{path}: folder {folder} does not exist; create it first")
    stem, ext = os.path.splitext(name)
    tmp = os.path.join(folder, f".{stem}.{secrets.token_hex(4)}.tmp{ext.lower()}")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as error:
        raise MarkerDataError(f"{path}: cannot write ({error.strerror or error})") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
