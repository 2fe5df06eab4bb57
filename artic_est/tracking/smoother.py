"""Offline Rauch–Tung–Striebel smoothing of a JerkEKF run, from the filter's stored states.

Run the filter with `record=True`, then `rts_smooth(ekf.model, ekf.history)`. Each backward
step predicts with the jerk model itself, x_p = F x_f[k], P_p = F P_f[k] F' + Q, then
C = P_f[k] F' P_p⁻¹, x_s[k] = x_f[k] ⊕ C (x_s[k+1] ⊖ x_p), and the covariance
P_s[k] = P_f[k] + C (P_s[k+1] - P_p) C' in its Joseph-like form
(I - C F) P_f (I - C F)' + C Q C' + C P_s[k+1] C': a sum of positive semi-definite terms, so
rounding cannot make it indefinite.

The prediction is the model's, not the one the filter stored: the filter holds its mean inside
the joint limits and caps a joint's variance at what its range allows, and a smoother that took
that clamped mean and capped covariance as x_p and P_p would amplify the difference through a
gain C grown by the cap (measured: a PIP joint smoothed to 371° after a 0.4 s gap at a limit).
Smoothed configurations are held inside the joint limits. A track restart (re-acquisition by
IK) starts a new segment: nothing is smoothed across it. `fall_back_to_filter` then checks each
segment against the markers: one the smoother fits worse than the filter did is kept as filtered.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..kernels import rts_step
from .ekf import History

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Smoothed:
    """Smoothed states at the filter's update times.

    Attributes:
        time: (K,) [s].
        q: (K, nq) configurations.
        qd, qdd: (K, nv) tangent velocity and acceleration.
        cov: (K, 3 nv, 3 nv) covariance of [q, qd, qdd].
        kept_filtered: Segments (between track restarts) left as the filter had them
            (`fall_back_to_filter`).
    """

    time: Array
    q: Array
    qd: Array
    qdd: Array
    cov: Array
    kept_filtered: int = 0

    @property
    def q_std(self) -> Array:
        """(K, nv) standard deviation of q."""
        nv = self.qd.shape[1]
        return np.sqrt(np.einsum("kii->ki", self.cov[:, :nv, :nv]))


def rts_smooth(model: MarkerModel, history: History) -> Smoothed:
    """Smooth a recorded filter run backwards in time."""
    if not history.time:
        raise ValueError("the filter history is empty: run JerkEKF(model, record=True) over a recording first")
    nv = model.nv
    n = len(history.time)
    q = np.array(history.q_filt)
    va = np.array(history.va_filt)
    cov = np.array(history.cov_filt)
    psd = np.ascontiguousarray(history.jerk_psd, dtype=float)
    delta = np.empty(3 * nv)
    for k in range(n - 2, -1, -1):
        if history.restart[k + 1]:
            continue
        dt = history.dt[k + 1]
        v, a = va[k, :nv], va[k, nv:]  # still the filtered state at k
        q_pred = model.integrate(q[k], (v + 0.5 * dt * a) * dt)
        delta[:nv] = model.difference(q_pred, q[k + 1])
        delta[nv : 2 * nv] = va[k + 1, :nv] - (v + dt * a)
        delta[2 * nv :] = va[k + 1, nv:] - a
        correction, cov[k] = rts_step(cov[k], cov[k + 1], delta, dt, psd)
        q[k] = model.clip(model.integrate(q[k], correction[:nv]))
        va[k] += correction[nv:]
    return Smoothed(np.array(history.time), q, va[:, :nv], va[:, nv:], cov)


WORSE_FIT = 1.5
"""A smoothed segment in which a marker's residual RMS passes this many times the filter's (and the filter's plus
one marker std) is kept as filtered."""


def segment_bounds(history: History) -> list[tuple[int, int]]:
    """(first, end) update indices of each segment of a filter run: a track restart starts one."""
    starts = [k for k, restart in enumerate(history.restart) if restart or k == 0]
    return list(zip(starts, starts[1:] + [len(history.time)]))


def fall_back_to_filter(model: MarkerModel, smoothed: Smoothed, history: History, times: Array, markers: Array) -> Smoothed:
    """The smoothed run with every segment the smoother fits worse than the filter replaced by the filter's states.

    Args:
        model: The marker model.
        smoothed: `rts_smooth(model, history)`.
        history: The filter run.
        times: The recording's frame times (T,) [s]; markers: its frames (T, M, 3) [m], NaN = missing.
    """
    rows = np.clip(np.searchsorted(times, smoothed.time), 0, len(times) - 1)  # the frame of each update
    q, qd, qdd, cov = smoothed.q.copy(), smoothed.qd.copy(), smoothed.qdd.copy(), smoothed.cov.copy()
    nv, kept, floor = model.nv, 0, float(np.max(model.marker_std))
    for first, end in segment_bounds(history):
        frames = markers[rows[first:end]]
        seen = ~np.isnan(frames[:, :, 0])  # (n, M)
        filtered = np.array(history.q_filt[first:end])
        by_filter, by_smoother = (_marker_rms(model, qs, frames, seen) for qs in (filtered, q[first:end]))
        if np.any(by_smoother > np.maximum(WORSE_FIT * by_filter, by_filter + floor)):
            va = np.array(history.va_filt[first:end])
            q[first:end], qd[first:end], qdd[first:end] = filtered, va[:, :nv], va[:, nv:]
            cov[first:end] = np.array(history.cov_filt[first:end])
            kept += 1
    return replace(smoothed, q=q, qd=qd, qdd=qdd, cov=cov, kept_filtered=kept)


def _marker_rms(model: MarkerModel, qs: Array, frames: Array, seen: npt.NDArray[np.bool_]) -> Array:
    """Per-marker RMS distance (M,) [m] between the model at configurations qs (n, nq) and frames (n, M, 3) where seen (0 if never)."""
    squared = np.sum((np.array([model.positions(x) for x in qs]) - np.where(seen[:, :, None], frames, 0.0)) ** 2, axis=2)
    return np.sqrt(np.sum(np.where(seen, squared, 0.0), axis=0) / np.maximum(seen.sum(axis=0), 1))
