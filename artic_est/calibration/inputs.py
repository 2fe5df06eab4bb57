"""The calibration's input, checked: the marker array, and the frames asked for with their IK seeds."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import CalibrationError
from .poses import DEFAULT_FRAMES, Progress, min_visible_markers, seed_poses, select_frames

Array = npt.NDArray[np.float64]


def _check_markers(model: MarkerModel, markers: npt.ArrayLike) -> Array:
    try:
        markers = np.asarray(markers, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError("markers: not an array of numbers; give positions (T, M, 3) in m, NaN = missing") from None
    m = model.n_markers
    if markers.ndim != 3 or markers.shape[1:] != (m, 3):
        raise CalibrationError(
            f"markers: shape {markers.shape} is not (T, M={m}, 3); give one (M, 3) frame per row, "
            f"markers in the model's order {list(model.marker_names)}"
        )
    if markers.shape[0] == 0:
        raise CalibrationError("markers: no frames; give a recording of at least a few frames")
    if np.isinf(markers).any():
        raise CalibrationError("markers: contains inf; write NaN for a missing marker")
    seen = ~np.isnan(markers).any(axis=2)  # (T, M)
    if not seen.any():
        raise CalibrationError("markers: every marker is missing in every frame; check that the labels match the model's markers")
    never = [n for n, s in zip(model.marker_names, seen.any(axis=0)) if not s]
    if never:
        raise CalibrationError(
            f"markers: model marker(s) {never} have no data in any frame, so calibration cannot place them; "
            "record them or remove them from the config"
        )
    return markers


def _frame_indices(model: MarkerModel, markers: Array, frames, progress: Progress | None) -> tuple[npt.NDArray[np.int64], Array]:
    """The frames to use and their IK seeds: chosen (None / a count), every usable one ("all"), or given (indices)."""
    if isinstance(frames, str):
        if frames != "all":
            raise CalibrationError(f"frames: '{frames}' is not a frame count; give a number, 'all', or a list of frame indices")
        usable = np.flatnonzero((~np.isnan(markers).any(axis=2)).sum(axis=1) >= min_visible_markers(model))
        if usable.size == 0:
            raise CalibrationError(
                f"markers: no frame sees {min_visible_markers(model)} or more markers, which a frame needs to tell its pose"
            )
        if progress is not None:
            progress("seeding poses", 0, 1)
        return usable.astype(np.int64), seed_poses(model, markers[usable])
    if frames is None or isinstance(frames, (int, np.integer)):
        n = DEFAULT_FRAMES if frames is None else int(frames)
        if n < 1:
            raise CalibrationError(f"frames: {n} is not a frame count; give 1 or more (default {DEFAULT_FRAMES})")
        return select_frames(model, markers, n, progress)
    indices = np.asarray(frames)
    if indices.ndim != 1 or indices.size == 0 or not np.issubdtype(indices.dtype, np.integer):
        raise CalibrationError("frames: give None, a frame count, or a non-empty list of frame indices")
    bad = indices[(indices < 0) | (indices >= len(markers))]
    if bad.size:
        raise CalibrationError(f"frames: index {int(bad[0])} is outside the recording's {len(markers)} frames (0..{len(markers) - 1})")
    if np.unique(indices).size != indices.size:
        raise CalibrationError("frames: an index is listed twice; list each frame once")
    empty = indices[np.isnan(markers[indices]).any(axis=2).all(axis=1)]
    if empty.size:
        raise CalibrationError(f"frames: frame {int(empty[0])} sees no marker; drop it from the list")
    indices = indices.astype(np.int64)
    return indices, seed_poses(model, markers[indices])
