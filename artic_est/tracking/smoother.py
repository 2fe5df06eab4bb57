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
The filter also holds its mean inside the limits, and at a limit stops the velocity and
acceleration outwards; the smoother corrects the state each update's own step made of the
prediction (`History.update`), not the held one: a hold is no measurement, and taken as one its
velocity jump was carried backwards by the gain (measured: the hand's ring DIP, seen by its
marker throughout, smoothed 50° off over 0.4 s before the filter touched its lower limit).
Smoothed configurations are then held inside the joint limits. A track restart (re-acquisition by
IK) starts a new segment: nothing is smoothed across it.

`fall_back_to_filter` then keeps two things from the filter, deciding from the markers and the filter's
own covariance only. (1) Per segment, the joints the markers leave to the prior: a filtered std (median
over the segment) beyond `PRIOR_DOMINATED` of the joint's range, and with it every joint that moves
exactly the same markers (the glove's PIP and DIP both move only the fingertip marker: the data see
their sum, not the split). There the filter's mean swings across the range and the linear backward
pass smooths it with a confidence it does not have (a simulated glove: smoothed σ 5-12° on DIP errors
of 20-30°, RMSE 1.0-1.4x the filter's). Those joints take the filter's estimate conditioned on the
smoothed rest at the same time, which keeps the fingertip marker where the filter had it. (2) A whole
segment the smoother fits worse than the filter did.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace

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
        kept_joints: Per joint name, the segments in which that joint alone was left as filtered
            (`prior_dominated`); empty when none.
    """

    time: Array
    q: Array
    qd: Array
    qdd: Array
    cov: Array
    kept_filtered: int = 0
    kept_joints: dict[str, int] = field(default_factory=dict)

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
    q_f, va_f = np.array(history.q_filt), np.array(history.va_filt)
    cov = np.array(history.cov_filt)
    psd = np.ascontiguousarray(history.jerk_psd, dtype=float)
    q_pred, va_pred = _predictions(model, q_f, va_f, history)
    # the filtered states as the markers alone made them: predicted, then the update's own step (not held at a limit)
    q, va = q_f.copy(), va_f.copy()
    update = np.array(history.update)
    for k in range(1, n):
        if not history.restart[k]:
            q[k] = model.integrate(q_pred[k], update[k, :nv])
            va[k] = va_pred[k] + update[k, nv:]
    delta = np.empty(3 * nv)
    for k in range(n - 2, -1, -1):
        if history.restart[k + 1]:
            continue
        delta[:nv] = model.difference(q_pred[k + 1], q[k + 1])
        delta[nv:] = va[k + 1] - va_pred[k + 1]
        correction, cov[k] = rts_step(cov[k], cov[k + 1], delta, history.dt[k + 1], psd)
        q[k] = model.integrate(q[k], correction[:nv])
        va[k] += correction[nv:]
    q = np.array([model.clip(x) for x in q])
    return Smoothed(np.array(history.time), q, va[:, :nv], va[:, nv:], cov)


def _predictions(model: MarkerModel, q_f: Array, va_f: Array, history: History) -> tuple[Array, Array]:
    """The jerk model's prediction of each update's state (K, nq) and (K, 2 nv) from the filtered one before it,
    with no joint limit (the filtered state where a track restarts)."""
    nv = model.nv
    q_pred, va_pred = q_f.copy(), va_f.copy()
    for k in range(1, len(q_f)):
        if history.restart[k]:
            continue
        dt = history.dt[k]
        v, a = va_f[k - 1, :nv], va_f[k - 1, nv:]
        q_pred[k] = model.integrate(q_f[k - 1], (v + 0.5 * dt * a) * dt)
        va_pred[k, :nv], va_pred[k, nv:] = v + dt * a, a
    return q_pred, va_pred


WORSE_FIT = 1.5
"""A smoothed segment in which a marker's residual RMS passes this many times the filter's (and the filter's plus
one marker std) is kept as filtered."""


def segment_bounds(history: History) -> list[tuple[int, int]]:
    """(first, end) update indices of each segment of a filter run: a track restart starts one."""
    starts = [k for k, restart in enumerate(history.restart) if restart or k == 0]
    return list(zip(starts, starts[1:] + [len(history.time)]))


PRIOR_DOMINATED = 0.15
"""A joint whose filtered std, median over a segment, passes this fraction of its range is left to the prior there
(the finger's DIP: 0.07-0.09 with 7 markers, smoothed to 0.4-0.7x the filter's RMSE; the glove's DIP: 0.18-0.28)."""


def prior_dominated(model: MarkerModel, variance: Array) -> npt.NDArray[np.bool_]:
    """Tangent coordinates (nv,) the markers leave to the prior over a segment, from the filter's q variances there (n, nv)
    [rad² or m²]: the joints past `PRIOR_DOMINATED`, and every joint moving exactly the same markers as one of them."""
    table = model.joint_table
    weak = np.zeros(model.nv, bool)
    weak[table.v_index] = np.sqrt(np.median(variance[:, table.v_index], axis=0)) > PRIOR_DOMINATED * table.span
    support = model.moved_by[:, table.v_index]  # (M, J)
    same = np.all(support[:, :, None] == support[:, None, :], axis=0)  # (J, J): joints moving the same markers
    kept = np.zeros(model.nv, bool)
    kept[table.v_index] = np.any(same & weak[table.v_index][None, :], axis=1)
    return kept


def fall_back_to_filter(model: MarkerModel, smoothed: Smoothed, history: History, times: Array, markers: Array) -> Smoothed:
    """The smoothed run with the filter's states wherever smoothing is not safe.

    In each segment the joints `prior_dominated` takes are the filter's, conditioned on the smoothed rest
    (`_keep_joints`); then a segment the smoother fits worse than the filter is replaced by the filter's
    states altogether.

    Args:
        model: The marker model.
        smoothed: `rts_smooth(model, history)`.
        history: The filter run.
        times: The recording's frame times (T,) [s]; markers: its frames (T, M, 3) [m], NaN = missing.
    """
    rows = np.clip(np.searchsorted(times, smoothed.time), 0, len(times) - 1)  # the frame of each update
    q, qd, qdd, cov = smoothed.q.copy(), smoothed.qd.copy(), smoothed.qdd.copy(), smoothed.cov.copy()
    nv, kept, floor = model.nv, 0, float(np.max(model.marker_std))
    variance = np.array([np.diagonal(c)[:nv] for c in history.cov_filt])  # (K, nv)
    table, kept_joints = model.joint_table, Counter[str]()
    for first, end in segment_bounds(history):
        joints = prior_dominated(model, variance[first:end])
        if joints.any():
            _keep_joints(model, joints, slice(first, end), history, q, qd, qdd, cov)
        frames = markers[rows[first:end]]
        seen = ~np.isnan(frames[:, :, 0])  # (n, M)
        filtered = np.array(history.q_filt[first:end])
        by_filter, by_smoother = (_marker_rms(model, qs, frames, seen) for qs in (filtered, q[first:end]))
        if np.any(by_smoother > np.maximum(WORSE_FIT * by_filter, by_filter + floor)):
            va = np.array(history.va_filt[first:end])
            q[first:end], qd[first:end], qdd[first:end] = filtered, va[:, :nv], va[:, nv:]
            cov[first:end] = np.array(history.cov_filt[first:end])
            kept += 1
        else:
            kept_joints.update(name for name, v in zip(table.names, table.v_index) if joints[v])
    return replace(smoothed, q=q, qd=qd, qdd=qdd, cov=cov, kept_filtered=kept, kept_joints=dict(kept_joints))


def _keep_joints(model: MarkerModel, joints: npt.NDArray[np.bool_], rows: slice, history: History,
                 q: Array, qd: Array, qdd: Array, cov: Array) -> None:
    """Replace, in place at `rows`, the smoothed states of the tangent coordinates `joints` (nv,) by the filter's,
    conditioned on the smoothed rest at the same time.

    With K those coordinates' [q, qd, qdd] entries and R the others: x_K = x_f,K + G (x_s,R - x_f,R),
    G = P_f,KR P_f,RR⁻¹, P_KK = P_f,KK - G P_f,RK + G P_s,RR G', P_KR = G P_s,RR (PSD: [G; I] P_s,RR [G; I]' plus
    the filter's Schur complement). The filter's correlations carry what the markers tie together: where the
    smoothed MCP moves, the PIP and DIP follow so that the fingertip marker stays where it was measured.
    """
    nv = model.nv
    v = np.flatnonzero(joints)
    kept = np.concatenate([v, nv + v, 2 * nv + v])
    rest = np.setdiff1d(np.arange(3 * nv), kept)
    for k in range(rows.start, rows.stop):
        p_f = history.cov_filt[k]
        va_f = history.va_filt[k]
        delta = np.concatenate([model.difference(history.q_filt[k], q[k]), qd[k] - va_f[:nv], qdd[k] - va_f[nv:]])
        gain = np.linalg.solve(p_f[np.ix_(rest, rest)], p_f[np.ix_(rest, kept)]).T  # G (n_K, n_R)
        delta[kept] = gain @ delta[rest]
        cov_rest = cov[k][np.ix_(rest, rest)]
        cov[k][np.ix_(kept, kept)] = p_f[np.ix_(kept, kept)] - gain @ p_f[np.ix_(rest, kept)] + gain @ cov_rest @ gain.T
        cov[k][np.ix_(kept, rest)] = gain @ cov_rest
        cov[k][np.ix_(rest, kept)] = cov[k][np.ix_(kept, rest)].T
        q[k] = model.clip(model.integrate(history.q_filt[k], delta[:nv]))
        qd[k], qdd[k] = va_f[:nv] + delta[nv : 2 * nv], va_f[nv:] + delta[2 * nv :]


def _marker_rms(model: MarkerModel, qs: Array, frames: Array, seen: npt.NDArray[np.bool_]) -> Array:
    """Per-marker RMS distance (M,) [m] between the model at configurations qs (n, nq) and frames (n, M, 3) where seen (0 if never)."""
    squared = np.sum((np.array([model.positions(x) for x in qs]) - np.where(seen[:, :, None], frames, 0.0)) ** 2, axis=2)
    return np.sqrt(np.sum(np.where(seen, squared, 0.0), axis=0) / np.maximum(seen.sum(axis=0), 1))
