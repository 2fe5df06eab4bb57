"""Compiled jerk-model prediction: the white-jerk transition, P <- F P F' + Q by 3x3 sub-blocks, the state step."""

from __future__ import annotations

import numpy as np

from .jit import _jit


@_jit
def jerk_transition(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate transition F (3, 3) and unit-density process noise Q (3, 3) of the white-jerk model.

    State [x, xd, xdd]; Q is for spectral density 1 (multiply by s):
    F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],
    Q = [[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]].
    """
    f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    d2, d3 = dt * dt, dt * dt * dt
    d4, d5 = d3 * dt, d3 * d2
    q = np.array([[d5 / 20.0, d4 / 8.0, d3 / 6.0], [d4 / 8.0, d3 / 3.0, d2 / 2.0], [d3 / 6.0, d2 / 2.0, dt]])
    return f, q


@_jit
def predict_covariance(cov: np.ndarray, dt: float, psd: np.ndarray) -> None:
    """P <- F P F' + Q in place, for the block layout [q (nv) | qd (nv) | qdd (nv)].

    F acts per tangent coordinate, so each (k, j) pair of coordinates is a 3x3 sub-block:
    O(9 nv²) work instead of the (3 nv)³ of a dense product.
    """
    nv = psd.shape[0]
    h = 0.5 * dt * dt
    _, qn = jerk_transition(dt)
    m = np.empty((3, 3))
    for k in range(nv):
        for j in range(k, nv):
            # m = F p (rows), where p[b, c] = P[b*nv + k, c*nv + j]
            for c in range(3):
                p0 = cov[k, c * nv + j]
                p1 = cov[nv + k, c * nv + j]
                p2 = cov[2 * nv + k, c * nv + j]
                m[0, c] = p0 + dt * p1 + h * p2
                m[1, c] = p1 + dt * p2
                m[2, c] = p2
            for b in range(3):
                n0 = m[b, 0] + dt * m[b, 1] + h * m[b, 2]
                n1 = m[b, 1] + dt * m[b, 2]
                n2 = m[b, 2]
                if k == j:
                    n0 += psd[k] * qn[b, 0]
                    n1 += psd[k] * qn[b, 1]
                    n2 += psd[k] * qn[b, 2]
                cov[b * nv + k, j] = n0
                cov[b * nv + k, nv + j] = n1
                cov[b * nv + k, 2 * nv + j] = n2
                # the (j, k) sub-block is the transpose
                cov[j, b * nv + k] = n0
                cov[nv + j, b * nv + k] = n1
                cov[2 * nv + j, b * nv + k] = n2


@_jit
def scale_coordinate(cov: np.ndarray, nv: int, k: int, f: float) -> None:
    """Scale the q, qd, qdd rows and columns of coordinate k in P (3 nv, 3 nv) by f, in place (their diagonal by f²)."""
    n = cov.shape[0]
    for b in range(3):
        idx = b * nv + k
        for c in range(n):
            cov[idx, c] *= f
            cov[c, idx] *= f


@_jit
def predict_state(
    va: np.ndarray, cov: np.ndarray, dt: float, psd: np.ndarray, max_variance: np.ndarray, q_std: np.ndarray
) -> np.ndarray:
    """Jerk-model prediction over dt [s]: va = [qd | qdd] and P in place; returns the q increment.

    A coordinate whose q variance would pass `max_variance` (nv,) (what its joint range allows; inf
    when unbounded) has its q, qd, qdd rows and columns of P scaled down together, so a joint
    nothing observes stays uncertain within its range instead of growing without bound.

    Returns dq (nv,) = (qd + qdd dt / 2) dt, to be applied with pin.integrate; q_std (nv,) gets the
    predicted std of q.
    """
    nv = psd.shape[0]
    dq = np.empty(nv)
    for k in range(nv):
        dq[k] = (va[k] + 0.5 * dt * va[nv + k]) * dt
        va[k] += va[nv + k] * dt
    predict_covariance(cov, dt, psd)
    for k in range(nv):
        if cov[k, k] > max_variance[k]:
            scale_coordinate(cov, nv, k, np.sqrt(max_variance[k] / cov[k, k]))
        q_std[k] = np.sqrt(cov[k, k])
    return dq

