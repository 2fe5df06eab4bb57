"""What the tests of tests/tracking share: a track scored against its truth, the jerk model's dense algebra, shuffled points."""

from __future__ import annotations

import numpy as np

from artic_est.kernels import jerk_transition
from artic_est.tracking.recording import tracking_errors

SETTLE_S = 0.5  # convergence time skipped before scoring


def scores(model, track, truth, start_s=SETTLE_S, end_s=np.inf):
    """RMSE (nv,) [rad or m] and 2σ coverage (nv,) of the track's rows within [start_s, end_s] [s]."""
    errors = tracking_errors(model, track, truth.time, truth.q)
    window = (track.time >= start_s) & (track.time <= end_s)
    rmse = np.sqrt(np.mean(errors[window] ** 2, axis=0))
    coverage = np.mean(np.abs(errors[window]) <= 2 * track.q_std[window], axis=0)
    return rmse, coverage


def transition_matrix(dt: float, nv: int) -> np.ndarray:
    """The jerk model's dense F (3 nv, 3 nv) in the block layout [q | qd | qdd]."""
    f, _ = jerk_transition(dt)
    return np.kron(f, np.eye(nv))


def random_spd(rng, n):
    """A random symmetric positive definite (n, n) matrix."""
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def shuffled(frame: np.ndarray, rng: np.random.Generator, strays: int = 0, spread_m: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """The frame's visible points shuffled, with strays near them: (points (K, 3), true marker per point, -1 = stray)."""
    seen = np.flatnonzero(~np.isnan(frame[:, 0]))
    lo, hi = np.nanmin(frame, axis=0) - spread_m, np.nanmax(frame, axis=0) + spread_m
    points = np.vstack([frame[seen], rng.uniform(lo, hi, (strays, 3))])
    owner = np.concatenate([seen, np.full(strays, -1)])
    order = rng.permutation(len(points))
    return points[order], owner[order]
