"""Compiled labelling of unlabelled points: gated Mahalanobis costs, the labelled frame, how long a marker is missing."""

from __future__ import annotations

import numpy as np

from .jit import _jit
from .update import _innovation3, _mahalanobis3

FORBIDDEN = 1e12
"""Cost of an assignment the gate does not allow (finite, so a rectangular problem stays solvable)."""


@_jit
def assignment_costs(cov: np.ndarray, jac: np.ndarray, positions: np.ndarray, variance: np.ndarray, points: np.ndarray,
                     gate: float, costs: np.ndarray) -> int:  # fmt: skip
    """Costs of labelling points by predicted markers: squared Mahalanobis distances, and a "missing" column per marker.

    Args:
        cov: Covariance whose leading (nv, nv) block is that of q.
        jac: d marker / d q at the predicted q, shape (M, 3, nv).
        positions: Predicted positions (M, 3) [m].
        variance: Marker noise variance (M,) [m²].
        points: Unlabelled points (K, 3) [m].
        gate: Chi-square threshold (3 dof): the cost of "marker i missing".
        costs: Output (M, K + M): costs[i, k] = r' S_i⁻¹ r for point k (FORBIDDEN beyond the gate
            and for a NaN point), costs[i, K + i] = gate, FORBIDDEN elsewhere in the missing columns.

    Returns:
        The number of points without NaN, or -1 if a point holds an inf (bad input).
    """
    n_markers, _, nv = jac.shape
    n_points = points.shape[0]
    n_finite = 0
    for k in range(n_points):
        if np.isinf(points[k, 0]) or np.isinf(points[k, 1]) or np.isinf(points[k, 2]):
            return -1
        if not (np.isnan(points[k, 0]) or np.isnan(points[k, 1]) or np.isnan(points[k, 2])):
            n_finite += 1
    t = np.empty((3, nv))
    s = np.empty((3, 3))
    r = np.empty(3)
    for i in range(n_markers):
        _innovation3(jac, cov, variance[i], i, t, s)
        for k in range(n_points):
            for a in range(3):
                r[a] = points[k, a] - positions[i, a]
            d2 = _mahalanobis3(s, r)
            costs[i, k] = d2 if d2 <= gate else FORBIDDEN
        for j in range(n_markers):
            costs[i, n_points + j] = gate if j == i else FORBIDDEN
    return n_finite


@_jit
def place_points(points: np.ndarray, rows: np.ndarray, cols: np.ndarray, costs: np.ndarray, frame: np.ndarray,
                 marker_point: np.ndarray) -> int:  # fmt: skip
    """The labelled frame from an assignment: marker rows[j] at points[cols[j]] when that is a real, allowed pair.

    Args:
        points: The points (K, 3) [m].
        rows, cols: The assignment (marker, column) pairs over an (M, K + M) cost matrix.
        costs: That cost matrix (`assignment_costs`).
        frame: Output (M, 3) [m], NaN for a missing marker.
        marker_point: Output point index per marker (M,), -1 = missing.

    Returns:
        The number of markers given a point.
    """
    n_points = points.shape[0]
    frame[:] = np.nan
    marker_point[:] = -1
    n = 0
    for j in range(rows.shape[0]):
        i, k = rows[j], cols[j]
        if k < n_points and costs[i, k] < FORBIDDEN:
            marker_point[i] = k
            frame[i, 0], frame[i, 1], frame[i, 2] = points[k, 0], points[k, 1], points[k, 2]
            n += 1
    return n


@_jit
def missing_age(marker_point: np.ndarray, n_points: int, t: float, since: np.ndarray) -> float:
    """How long [s] a marker has had no point while points were left over: `since` (M,) updated in place.

    Args:
        marker_point: Point index per marker (M,), -1 = missing.
        n_points: Points in the frame.
        t: The frame's time [s].
        since: Per marker, the time it has been missing since with points left over (inf: not).

    Returns:
        The longest such time over the markers (0 when none).
    """
    n_assigned = 0
    for i in range(marker_point.shape[0]):
        if marker_point[i] >= 0:
            n_assigned += 1
    oldest = 0.0
    for i in range(marker_point.shape[0]):
        if marker_point[i] >= 0 or n_points == n_assigned:
            since[i] = np.inf
        else:
            if since[i] > t:
                since[i] = t
            if t - since[i] > oldest:
                oldest = t - since[i]
    return oldest
