"""Compiled Rauch–Tung–Striebel step of the jerk model (the backward pass of `artic_est.tracking.smoother`)."""

from __future__ import annotations

import numpy as np

from .jit import _jit
from .prediction import jerk_transition


@_jit
def rts_step(
    cov_filt: np.ndarray, cov_smooth_next: np.ndarray, delta: np.ndarray, dt: float, psd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One backward Rauch–Tung–Striebel step of the jerk model, block layout [q | qd | qdd].

    The prediction is the model's own, P_p = F P_f F' + Q (not the filter's, whose joint-range cap
    on the variance would make C too large: C = P_f F' P_p⁻¹ must come from the same P_p as the
    linear prediction the smoother corrects). C by Cholesky of P_p, correction = C delta, and
    P_s = (I - C F) P_f (I - C F)' + C (Q + P_s,next) C' (a sum of PSD terms).

    Args:
        cov_filt: P_f at step k (n, n). cov_smooth_next: P_s at k + 1 (n, n).
        delta: x_s,next ⊖ F x_f (n,): the smoothed state at k + 1 against the model's prediction
            from the filtered one at k. dt: step k -> k + 1 [s]. psd: (nv,).

    Returns:
        (correction (n,) to apply to x_f at k, P_s at k (n, n)).
    """
    n = cov_filt.shape[0]
    nv = psd.shape[0]
    f3, qn = jerk_transition(dt)
    f = np.zeros((n, n))  # F = kron(f3, I)
    q = np.zeros((n, n))  # Q = kron(qn, diag(psd))
    for b in range(3):
        for c in range(3):
            for k in range(nv):
                f[b * nv + k, c * nv + k] = f3[b, c]
                q[b * nv + k, c * nv + k] = qn[b, c] * psd[k]
    fp = f @ cov_filt  # F P_f (n, n)
    cov_pred = fp @ f.T + q
    cov_pred = 0.5 * (cov_pred + cov_pred.T)
    gain = np.linalg.solve(cov_pred, fp).T  # C = (P_p⁻¹ F P_f)' = P_f F' P_p⁻¹
    reduce = np.eye(n) - gain @ f
    smoothed = reduce @ cov_filt @ reduce.T + gain @ (q + cov_smooth_next) @ gain.T
    return gain @ delta, 0.5 * (smoothed + smoothed.T)
