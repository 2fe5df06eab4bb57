"""What a simulated Motive streams of one recording frame: its marker set, labelled-marker list and unlabelled points.

The markers of the served set are asset `ASSET_ID`, members 1, 2, ... in the description's order,
each in the labelled-marker list with a size, flags and a residual; a marker missing (NaN) in the
recording is there at 0, 0, 0, flagged occluded. The unlabelled points (stray reflections, or every
marker when nothing is labelled, in a random order) get ids 1, 2, ... (asset 0), in both the
labelled-marker list and the legacy unlabelled list.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .natnet_protocol import LABELLED, MAX_PAYLOAD

Array = npt.NDArray[np.float64]

MARKER_SIZE_M = 0.0127
"""Diameter of the simulated markers [m] (a half-inch marker)."""
RESIDUAL_M = 0.0003
"""Residual streamed for every visible labelled marker [m]."""
VISIBLE = 0x02 | 0x08
"""Labelled-marker flags of a visible marker of an asset: point-cloud solved, has a model."""
OCCLUDED = 0x01 | 0x08
"""Labelled-marker flags of an occluded marker of an asset."""
UNLABELLED = 0x02 | 0x10
"""Labelled-marker flags of an unlabelled marker: point-cloud solved, unlabelled."""
ASSET_ID = 1
"""Asset id of the served marker set (the high 16 bits of its labelled markers' ids)."""


def checked_unlabelled(unlabelled: npt.ArrayLike, n_frames: int) -> Array:
    """Extra unlabelled points (T, K, 3) [m] as an array; MarkerDataError unless T is `n_frames`."""
    extra = np.asarray(unlabelled, dtype=float)
    if extra.ndim != 3 or extra.shape[0] != n_frames or extra.shape[2] != 3:
        raise MarkerDataError(f"unlabelled: shape {extra.shape} is not (T={n_frames}, K, 3)")
    return extra


def check_fits(set_name: str, names: Sequence[str], n_points: int) -> None:
    """MarkerDataError unless the frames and model definitions of `n_points` markers (those `names` of `set_name`) fit one packet."""
    worst = 256 + len(set_name) + sum(len(n.encode()) + 1 for n in names) + n_points * (2 * 12 + LABELLED.itemsize)
    if worst > MAX_PAYLOAD:
        raise MarkerDataError(f"NatNetServer: {n_points} markers may not fit one NatNet packet ({MAX_PAYLOAD} bytes); stream fewer")


def frame_entries(
    markers: Array, unlabelled: Array | None, set_name: str, labelled: bool, marker_sets: bool, order_rng: np.random.Generator
) -> tuple[dict[str, Array], np.ndarray, Array]:
    """The entries of one frame, for `natnet_protocol.encode_frame` (see the module doc).

    Args:
        markers: The recording's markers (M, 3) [m] in this frame, NaN = occluded.
        unlabelled: Extra unlabelled points (K, 3) [m] in this frame (NaN = not seen), or None.
        set_name: Name of the marker set.
        labelled: Stream the markers as the labelled marker set; False: as unlabelled points in a random order.
        marker_sets: Stream the marker set's positions too (Motive's "Asset Markers").
        order_rng: The random order of the unlabelled points when not `labelled`.

    Returns:
        ({set name: positions (M, 3) [m]} or {}, the labelled-marker list of dtype LABELLED, the unlabelled points (K', 3) [m]).
    """
    visible = cast("npt.NDArray[np.bool_]", ~np.isnan(markers).any(axis=1))  # (M,)
    extra = np.empty((0, 3)) if unlabelled is None else unlabelled[~np.isnan(unlabelled).any(axis=1)]
    named = np.zeros(len(markers) if labelled else 0, dtype=LABELLED)
    if labelled:
        sets = {set_name: markers} if marker_sets else {}
        named["id"] = (ASSET_ID << 16) | np.arange(1, len(markers) + 1)
        named["pos"] = np.where(visible[:, None], markers, 0.0)
        named["flags"] = np.where(visible, VISIBLE, OCCLUDED)
        named["residual"] = np.where(visible, RESIDUAL_M, 0.0)
        points = extra
    else:
        sets = {}
        points = np.concatenate([markers[visible], extra])
        points = points[order_rng.permutation(len(points))]
    loose = np.zeros(len(points), dtype=LABELLED)
    loose["id"] = np.arange(1, len(points) + 1)
    loose["pos"] = points
    loose["flags"] = UNLABELLED
    named["size"] = loose["size"] = MARKER_SIZE_M
    return sets, np.concatenate([named, loose]), points
