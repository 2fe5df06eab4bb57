"""The model's markers from a track: predicted positions and their std, the gap-filled recording, the C3D of results.

A Track's row k holds the configuration q[k] and its covariance q_cov[k] (nv, nv, tangent space);
the model's marker i is at h_i(q[k]) [m] (h of the model the track was made with, `Track.model`:
the refined one after `track --refine`) and, to first order, has the covariance J_i P J_iᵀ with
J_i = d h_i / d v (3, nv, LOCAL_WORLD_ALIGNED) and P = q_cov[k]: `predict_markers` gives the
positions and sqrt(diag(J P Jᵀ)) per coordinate. That std is the estimate's uncertainty only: the
marker noise (where a new measurement would fall) and the parameters' own uncertainty (a calibrated
model's covariance; `consider` carries only what it does to q) are not in it, so a marker on a
fixed base's root link (moved by no joint) has std 0. A row whose q_std is not finite (the filter
before its first frame with a marker seen) is no estimate: NaN.

Rows and frames: the results below are per marker frame of the recording. A track's rows must be
frames of it (exactly their times: a filtered track without an output grid, or the smoother's
states, which are the frames it updated at); a frame without a row has no estimate.

`fill_markers` / `write_filled` (`track --filled FILE`): each marker where measured (the very
same float), the model's prediction where it is missing, and beside FILE `<stem>.filled.npz` with
`time (T,)` [s], `labels (M,)`, `filled (T, M)` (True where predicted) and `std (T, M, 3)` [m]
(the prediction's std; 0 where measured, NaN where the marker stays missing: no estimate there).

`write_results_c3d` (`track --out result.c3d`), the points in this order, POINT:UNITS mm:

- `<marker>`: the recording's markers in model order [mm], invalid (residual -1) where missing;
- `<marker>_model`: the model's markers at the estimate [mm] at every frame with an estimate;
- `<joint>` for every revolute or continuous joint: the angle [deg] in X, 0 in Y and Z, listed in
  POINT:ANGLES (Vicon's angle points, POINT:ANGLE_UNITS deg) — the angles CSV's values in degrees;
- `<joint>` for every prismatic joint: the position [mm] in X, 0 in Y and Z, listed in
  POINT:SCALARS (POINT:SCALAR_UNITS mm);
- a floating base: `base`, its orientation as body-fixed X-Y-Z Euler angles [deg] (R = Rx · Ry · Rz,
  unwrapped over time, as the .mot's base_rx, base_ry, base_rz), listed in POINT:ANGLES, and
  `base_origin`, the root's origin in the world [mm], a regular point.

Angles and model markers are invalid (residual -1) at frames without an estimate. POINT:DESCRIPTIONS
says what each point is. The file is written by `sources.c3d.write_c3d_points` (long recordings,
beyond 65,535 frames, included) and can be read back as a marker file (`--markers`): the measured
markers match the model's names.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import ArticError, TrackingError
from ..sources.base import MarkerData, atomic_output
from ..sources.c3d import write_c3d_points
from ..tracking.recording import Track, output_times
from .angles import angle_columns, check_output_path
from .opensim import base_euler_xyz

Array = npt.NDArray[np.float64]

FILLED_FORMATS = (".trc", ".c3d", ".csv", ".npz")
"""Marker files `write_filled` writes (`sources.files.write_markers`)."""

M_PER_MM = 1e-3  # the file's markers are in mm: divided by this, as `sources.c3d.write_c3d` does


class MarkerPrediction(NamedTuple):
    """The model's markers at track rows.

    Attributes:
        positions: (K, M, 3) [m], world frame; NaN at a row that is no estimate.
        std: (K, M, 3) [m], sqrt(diag(J P Jᵀ)) per coordinate; NaN at a row that is no estimate.
    """

    positions: Array
    std: Array


def estimated_rows(track: Track) -> npt.NDArray[np.bool_]:
    """(K,) True at the rows that are an estimate: every q_std finite (False before the filter's first frame with a marker)."""
    return np.asarray(np.isfinite(track.q_std).all(axis=1), dtype=bool)


def _row_index(track: Track, rows: npt.ArrayLike | None) -> npt.NDArray[np.int64]:
    return np.arange(len(track)) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)


def tracked_model(model: MarkerModel, track: Track) -> MarkerModel:
    """The model that places the track's markers: the one it was tracked with (`Track.model`, e.g. refined), else `model`.

    Raises:
        TrackingError: the track's model has other markers than `model`.
    """
    if track.model is None:
        return model
    if track.model.marker_names != model.marker_names:
        raise TrackingError(f"model: markers {list(model.marker_names)}, the track's model {list(track.model.marker_names)}; "
                            "give the model the track was made with")
    return track.model


def model_markers(model: MarkerModel, track: Track, rows: npt.ArrayLike | None = None) -> Array:
    """The model's markers (R, M, 3) [m] at the track's rows `rows` (R,) (default all K); NaN at a row that is no estimate.

    `model` is the tracked model; the track's own `model` (its parameters, refined or not) places them when it has one.
    """
    model = tracked_model(model, track)
    index = _row_index(track, rows)
    valid = estimated_rows(track)
    positions = np.full((len(index), model.n_markers, 3), np.nan)
    for r, k in enumerate(index):
        if valid[k]:
            positions[r] = model.kinematics(track.q[k])[0]
    return positions


def predict_markers(model: MarkerModel, track: Track, rows: npt.ArrayLike | None = None) -> MarkerPrediction:
    """The model's markers and their std at the track's rows.

    Args:
        model: The tracked model; the track's own `model` (`tracked_model`) is used when it has one.
        track: The estimates; q (K, nq) and q_cov (K, nv, nv) are read.
        rows: Row indices (R,) to predict at (default all K).

    Returns:
        positions (R, M, 3) [m] and std (R, M, 3) [m] (see `MarkerPrediction`).
    """
    model = tracked_model(model, track)
    index = _row_index(track, rows)
    valid = estimated_rows(track)
    positions = np.full((len(index), model.n_markers, 3), np.nan)
    std = np.full_like(positions, np.nan)
    for r, k in enumerate(index):
        if valid[k]:
            position, jac = model.kinematics(track.q[k])  # (M, 3), (M, 3, nv) LOCAL_WORLD_ALIGNED
            variance = np.einsum("mij,jl,mil->mi", jac, track.q_cov[k], jac)  # diag of J P Jᵀ per marker
            positions[r], std[r] = position, np.sqrt(np.maximum(variance, 0.0))
    return MarkerPrediction(positions, std)


def frame_rows(track: Track, times: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """The track row at each marker frame: (T,) indices, -1 where a frame has no row.

    Raises:
        TrackingError: a track row is not at a frame's time (an output grid: `output_hz`).
    """
    times = np.asarray(times, dtype=float)
    if len(track) == len(times) and np.array_equal(track.time, times):
        return np.arange(len(times), dtype=np.int64)
    at = np.minimum(np.searchsorted(times, track.time), len(times) - 1)
    off = times[at] != track.time
    if off.any():
        k = int(np.argmax(off))
        raise TrackingError(
            f"track row {k} at {track.time[k]:.6g} s is not a marker frame: these results are per frame of the recording; "
            "track without `output_hz`"
        )
    rows = np.full(len(times), -1, dtype=np.int64)
    rows[at] = np.arange(len(track))
    return rows


def check_frame_grid(model: MarkerModel, times: npt.ArrayLike, output_hz: float | None, what: str) -> None:
    """Refuse an output grid (`output_hz` [Hz]) for results that are per marker frame, unless the grid is the frames.

    Args:
        what: The output, for the message (e.g. "the C3D of results").

    Raises:
        TrackingError: one line naming the rates and the fix.
    """
    if output_hz is None:
        return
    times = np.asarray(times, dtype=float)
    grid = output_times(model, times, output_hz)
    if len(grid) != len(times) or not np.array_equal(grid, times):
        rate = (len(times) - 1) / max(float(times[-1] - times[0]), 1e-12)
        raise TrackingError(
            f"output_hz {output_hz:g}: {what} has one row per marker frame (about {rate:.6g} Hz), not a {output_hz:g} Hz grid; "
            "leave `output_hz` out (it sets the rows of .csv, .npz, .mot and .sto)"
        )


def _model_order(model: MarkerModel, data: MarkerData) -> None:
    if data.markers.shape[1] != model.n_markers:
        raise TrackingError(f"markers have {data.markers.shape[1]} columns, the model {model.n_markers}; match them by label first")


# gap-filled markers ------------------------------------------------------------------------------


@dataclass(frozen=True)
class FilledMarkers:
    """A recording with its gaps filled by the model.

    Attributes:
        data: The recording (T frames, M markers in model order) [m]: measured samples as they
            were, missing ones the model's prediction; NaN where there is no estimate.
        filled: (T, M) True where the sample is a prediction.
        std: (T, M, 3) [m] the prediction's std per coordinate; 0 where measured, NaN where still missing.
    """

    data: MarkerData
    filled: npt.NDArray[np.bool_]
    std: Array


def fill_markers(model: MarkerModel, track: Track, data: MarkerData) -> FilledMarkers:
    """Fill the missing markers of `data` with the model's markers at the track's estimates.

    Args:
        model: The tracked model.
        track: Its estimates at frames of `data` (the filter's or the smoother's; see `frame_rows`).
        data: The recording tracked, markers in model order (T, M, 3) [m], NaN = missing.

    Raises:
        TrackingError: the markers are not in model order, or the track's rows are not frames.
    """
    _model_order(model, data)
    rows = frame_rows(track, data.times)
    missing = np.asarray(np.isnan(data.markers).any(axis=2), dtype=bool)  # (T, M)
    markers = data.markers.copy()
    std = np.zeros(markers.shape)
    std[missing] = np.nan
    frames = np.flatnonzero(missing.any(axis=1) & (rows >= 0))  # frames with a gap and a track row
    prediction = predict_markers(model, track, rows[frames])
    gaps = missing[frames][..., None]  # (F, M, 1)
    markers[frames] = np.where(gaps, prediction.positions, markers[frames])  # measured samples left as they are
    std[frames] = np.where(gaps, prediction.std, std[frames])
    filled = missing & ~np.isnan(markers).any(axis=2)
    return FilledMarkers(MarkerData(data.times, markers, data.labels, data.rate), filled, std)


def filled_flags_path(path: str | os.PathLike) -> str:
    """`<stem>.filled.npz` beside a gap-filled marker file: `trial.trc` -> `trial.filled.npz`."""
    return os.path.splitext(os.fspath(path))[0] + ".filled.npz"


def check_filled_path(path: str | os.PathLike, keep: Sequence[str | os.PathLike | None] = ()) -> None:
    """ArticError unless `path` and its `<stem>.filled.npz` can be written (checked before long work).

    Args:
        path: The gap-filled marker file (`FILLED_FORMATS`).
        keep: Files neither may be (the recording read, the angles file); None entries are skipped.
    """
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in FILLED_FORMATS:
        raise ArticError(f"path {path}: unknown marker file type '{ext}'; write one of {', '.join(FILLED_FORMATS)}")
    flags = filled_flags_path(path)
    for other in (k for k in keep if k is not None):
        for target in (path, flags):
            if os.path.abspath(target) == os.path.abspath(other):
                raise ArticError(f"path {path}: would write {target}, which is {other} too; give another name")
    for target in (path, filled_flags_path(path)):
        check_output_path(target)  # a file name, in a folder that exists and is writable


def write_filled(path: str | os.PathLike, filled: FilledMarkers) -> None:
    """Write the gap-filled recording to `path` (by extension, `sources.files.write_markers`) and its flags beside it.

    Both files are written to temporary names and moved into place: on a failure or an interrupt
    neither is left half-written, and a marker file whose flags could not follow is removed.

    Raises:
        ArticError: the path is refused (`check_filled_path`) or a file cannot be written.
    """
    from ..sources.files import write_markers

    check_filled_path(path)
    data = filled.data
    before = _stamp(path)
    try:
        with atomic_output(filled_flags_path(path)) as tmp:
            np.savez(tmp, time=data.times, labels=np.array(data.labels, dtype=str), filled=filled.filled, std=filled.std,
                     units=np.array("m"))
            write_markers(path, data)  # atomic itself; the flags follow it into place
    except BaseException:
        if _stamp(path) != before:  # the marker file landed, its flags did not: take it back
            with contextlib.suppress(OSError):
                os.remove(path)
        raise


def _stamp(path: str | os.PathLike) -> tuple[int, int] | None:
    """A file's (inode, mtime [ns]), None if absent: tells whether it was replaced."""
    try:
        status = os.stat(path)
    except FileNotFoundError:
        return None
    return status.st_ino, status.st_mtime_ns


# the C3D of results ---------------------------------------------------------------------------------


def results_points(model: MarkerModel, track: Track, data: MarkerData) -> tuple[list[str], Array, dict[str, list[str]]]:
    """What `write_results_c3d` writes (module doc): labels (P,), points (T, P, 3) as the file holds them
    ([mm] or [deg]; NaN = invalid) and the POINT string parameters (ANGLES, SCALARS, their units, DESCRIPTIONS)."""
    _model_order(model, data)
    rows = frame_rows(track, data.times)
    has = rows >= 0
    has[has] = estimated_rows(track)[rows[has]]
    at = rows[has]  # the track row of each frame with an estimate
    n_frames = len(data)

    def per_frame(values: Array) -> Array:  # (K, ...) at track rows -> (T, ...) at frames, NaN without an estimate
        out = np.full((n_frames,) + values.shape[1:], np.nan)
        out[has] = values[at]
        return out

    def point(x: Array) -> Array:  # a value per frame in X, 0 in Y and Z
        return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)

    names = list(model.marker_names)
    labels = names + [f"{n}_model" for n in names]
    descriptions = ["measured marker [mm]"] * len(names) + ["model marker at the estimate [mm]"] * len(names)
    predicted = np.full((n_frames, len(names), 3), np.nan)
    predicted[has] = model_markers(model, track, at) / M_PER_MM
    blocks = [data.markers / M_PER_MM, predicted]
    angles: list[str] = []
    scalars: list[str] = []
    columns = angle_columns(model, track, degrees=True)
    table = model.joint_table
    for name, prismatic in zip(table.names, table.prismatic):
        blocks.append(point(per_frame(columns[name] / M_PER_MM if prismatic else columns[name]))[:, None])
        labels.append(name)
        (scalars if prismatic else angles).append(name)
        descriptions.append("joint position [mm] in X" if prismatic else "joint angle [deg] in X")
    if model.floating:
        euler = np.full((len(track), 3), np.nan)
        valid = estimated_rows(track)
        if valid.any():
            euler[valid] = np.degrees(base_euler_xyz(track.q[valid, 3:7]))
        blocks += [per_frame(euler)[:, None], per_frame(track.q[:, :3] / M_PER_MM)[:, None]]
        labels += ["base", "base_origin"]
        angles.append("base")
        descriptions += ["base orientation: body-fixed XYZ Euler angles [deg], R = Rx Ry Rz", "base origin in the world [mm]"]
    parameters = {"ANGLES": angles, "ANGLE_UNITS": ["deg"] if angles else [], "SCALARS": scalars,
                  "SCALAR_UNITS": ["mm"] if scalars else [], "DESCRIPTIONS": descriptions}
    return labels, np.concatenate(blocks, axis=1), parameters


def write_results_c3d(path: str | os.PathLike, model: MarkerModel, track: Track, data: MarkerData) -> None:
    """Write a track's results with the recording as one C3D file (module doc): markers, model markers, angles.

    Args:
        path: The .c3d file; replaced only once it is complete.
        model: The tracked model.
        track: Its estimates at frames of `data` (no output grid; see `frame_rows`).
        data: The recording tracked, markers in model order [m], times (k0 + k) / rate.

    Raises:
        TrackingError: the track's rows are not frames of `data`, or the markers are not in model order.
        MarkerDataError: the file cannot be written (labels that clash, uneven times, a bad folder).
    """
    labels, points, parameters = results_points(model, track, data)
    write_c3d_points(path, data.times, points, labels, data.rate, "mm", parameters)
