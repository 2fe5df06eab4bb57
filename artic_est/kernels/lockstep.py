"""Compiled lockstep of B filters on one recording: each frame's prediction, or kinematics and update, of all of them in one call.

Each filter b is `JerkEKF`'s per-step algebra on its own rows (the same kernels in the same
order, so its numbers are the filter's to the bit); a Euclidean model (nq == nv) also moves
its q here, `advance_euclidean`'s q + dq inside the limits.
"""

from __future__ import annotations

import numpy as np

from .jit import _jit
from .kinematics import marker_kinematics
from .limits import enforce_limits
from .prediction import predict_state
from .update import gated_update

LOG_2PI = float(np.log(2.0 * np.pi))


@_jit
def predict_all(
    q: np.ndarray, va: np.ndarray, cov: np.ndarray, dt: float, psd: np.ndarray, max_variance: np.ndarray, q_std: np.ndarray,
    dq: np.ndarray, euclidean: bool, q_index: np.ndarray, v_index: np.ndarray, lower: np.ndarray, upper: np.ndarray,
) -> None:
    """`predict_state` of every filter over dt [s], each with its jerk spectral densities psd (B, nv): q (B, nq) (Euclidean),
    va (B, 2 nv), cov (B, 3 nv, 3 nv), q_std (B, nv) in place; dq (B, nv) gets each q increment (for a model that is not
    Euclidean, to apply outside)."""
    for b in range(q.shape[0]):
        dq[b] = predict_state(va[b], cov[b], dt, psd[b], max_variance, q_std[b])
        if euclidean:
            q[b] += dq[b]
            enforce_limits(q[b], va[b], q_index, v_index, lower, upper)


@_jit
def update_all(
    placements, jacobians, marker_joint: np.ndarray, marker_local: np.ndarray, support: np.ndarray, rot_base: np.ndarray,
    trans_base: np.ndarray, positions: np.ndarray, jac: np.ndarray, cov: np.ndarray, va: np.ndarray, frame: np.ndarray,
    variance: np.ndarray, gate: float, coupling: np.ndarray, coupling_residual: np.ndarray, coupling_variance: np.ndarray,
    dq: np.ndarray, used: np.ndarray, gated: np.ndarray, q_std: np.ndarray, n_used: np.ndarray, log_likelihood: np.ndarray,
    q: np.ndarray, euclidean: bool, q_index: np.ndarray, v_index: np.ndarray, lower: np.ndarray, upper: np.ndarray,
) -> bool:
    """Every filter's markers (`marker_kinematics` from its joint placements (B, n_joints, 12) and Jacobian (B, 6, nv)) and
    `gated_update` on one frame (M, 3) [m]; a filter that used markers adds their log-density to log_likelihood (B,)
    and (Euclidean) moves q by dq. Per filter b the arguments are `marker_kinematics`' and `gated_update`'s, row b
    (marker_local (B, M, 3), rot_base (B, 3, 3), trans_base (B, 3), positions (B, M, 3), jac (B, M, 3, nv),
    coupling_residual (B, n_c), dq, used, gated, q_std, n_used (B,)). False if the frame holds an inf."""
    for b in range(q.shape[0]):
        marker_kinematics(
            placements[b], jacobians[b], marker_joint, marker_local[b], support, rot_base[b], trans_base[b], positions[b], jac[b]
        )
        nis, count, _, logdet = gated_update(
            cov[b], va[b], jac[b], frame, positions[b], variance, gate, coupling, coupling_residual[b], coupling_variance,
            dq[b], used[b], gated[b], q_std[b],
        )
        if count < 0:
            return False
        n_used[b] = count
        if count:
            dof = 3 * count + coupling.shape[0]
            log_likelihood[b] -= 0.5 * (nis + logdet + dof * LOG_2PI)
            if euclidean:
                q[b] += dq[b]
                enforce_limits(q[b], va[b], q_index, v_index, lower, upper)
    return True
