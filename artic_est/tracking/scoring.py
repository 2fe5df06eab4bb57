"""A track scored against a truth: per tangent coordinate, its RMSE and how often its 2σ band covers the error."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from ..body.model import MarkerModel
    from .recording import Track

SETTLE_S = 1.0  # the filter's convergence from its first guess, left out of the scores [s]


class CoordinateScore(NamedTuple):
    """One tangent coordinate's error against the truth over the settled rows.

    Attributes:
        name: The coordinate (`MarkerModel.tangent_names`).
        linear: True for a length in [m] (a prismatic joint, base_x / y / z), False for an angle in [rad].
        rmse: Root-mean-square error in [m] or [rad].
        coverage: Fraction of the rows whose error is within 2 q_std, in [0, 1] (0.95 when the std is right).
    """

    name: str
    linear: bool
    rmse: float
    coverage: float


def settled_rows(time: npt.ArrayLike, settle_s: float = SETTLE_S) -> int:
    """How many first rows to leave out: those in the first `settle_s` [s], at most a tenth of the track."""
    time = np.asarray(time, dtype=float)
    if len(time) == 0:
        return 0
    early = int(np.searchsorted(time - time[0], settle_s - 1e-9))  # rows strictly before t0 + settle_s (a float's slack)
    return min(len(time) // 10, early)


def score_track(model: MarkerModel, track: Track, errors: npt.ArrayLike, settle_s: float = SETTLE_S) -> list[CoordinateScore]:
    """RMSE and 2σ coverage of each tangent coordinate, after the first `settle_s` [s] of convergence.

    Args:
        model: The model tracked.
        track: The track, K rows (its `time` [s] and `q_std` (K, nv)).
        errors: (K, nv) tangent-space error of the track against the truth (`tracking.tracking_errors`).
        settle_s: Time from the track's start left out [s] (at most a tenth of the rows).

    Returns:
        One score per tangent coordinate (nv), in `model.tangent_names` order.
    """
    errors = np.asarray(errors, dtype=float)
    settled = slice(settled_rows(track.time, settle_s), None)
    scores = []
    prismatic = dict(zip(model.joint_table.names, model.joint_table.prismatic.tolist()))
    for k, name in enumerate(model.tangent_names):
        linear = prismatic.get(name, False) or name in ("base_x", "base_y", "base_z")
        e = errors[settled, k]
        rmse = float(np.sqrt(np.mean(e**2)))
        coverage = float(np.mean(np.abs(e) <= 2 * track.q_std[settled, k]))
        scores.append(CoordinateScore(name, linear, rmse, coverage))
    return scores
