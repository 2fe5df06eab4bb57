"""Offline Rauch–Tung–Striebel smoothing of a JerkEKF run, from the filter's stored predictions.

Run the filter with `record=True`, then `rts_smooth(ekf.model, ekf.history)`. Each backward
step: C = P_f[k] F' P_p[k+1]⁻¹, x_s[k] = x_f[k] ⊕ C (x_s[k+1] ⊖ x_p[k+1]), and the covariance
P_s[k] = P_f[k] + C (P_s[k+1] - P_p[k+1]) C' in its Joseph-like form
(I - C F) P_f (I - C F)' + C Q C' + C P_s[k+1] C': a sum of positive semi-definite terms, so
rounding cannot make it indefinite. A track restart (re-acquisition by IK) starts a new
segment: nothing is smoothed across it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .ekf import History
from .kernels import rts_step
from .model import MarkerModel

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Smoothed:
    """Smoothed states at the filter's update times.

    Attributes:
        time: (K,) [s].
        q: (K, nq) configurations.
        qd, qdd: (K, nv) tangent velocity and acceleration.
        cov: (K, 3 nv, 3 nv) covariance of [q, qd, qdd].
    """

    time: Array
    q: Array
    qd: Array
    qdd: Array
    cov: Array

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
        delta[:nv] = model.difference(history.q_pred[k + 1], q[k + 1])
        delta[nv:] = va[k + 1] - history.va_pred[k + 1]
        correction, cov[k] = rts_step(cov[k], history.cov_pred[k + 1], cov[k + 1], delta, history.dt[k + 1], psd)
        q[k] = model.integrate(q[k], correction[:nv])
        va[k] += correction[nv:]
    return Smoothed(np.array(history.time), q, va[:, :nv], va[:, nv:], cov)
