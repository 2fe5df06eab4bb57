"""Compiled kernels of the filter that carries the model's parameters p (`refine.ParameterEKF`).

The joint covariance over [x = (q, qd, qdd) | p] is kept in three blocks: P_xx (3 nv, 3 nv),
C = cov(x, p) (3 nv, F) and Σ_pp (F, F). The markers see q and p through a sparse Jacobian,
stored per marker as its structurally non-zero columns of [q | p] (`measured_jacobian`).

* `measured_jacobian`: those columns at the current pose (d h / d q from the kinematics, d h / d p
  from the joint placements).
* `predict_cross`: C <- F C over dt, and the joint-range cap on P_xx and C's rows together.
* `consider_update`: the gated update in innovation form, Schmidt (p held) or augmented (p updated).
"""

from __future__ import annotations

import numpy as np

from .jit import _jit
from .prediction import scale_coordinate
from .update import _hand_out, _mahalanobis3

Q_COLUMN, BASE_XYZ, BASE_ROTATION, SEGMENT, OFFSET = 0, 1, 2, 3, 4
"""What one measured column of a marker is (`measured_jacobian`'s `kind`)."""


@_jit
def measured_jacobian(
    jac: np.ndarray,
    positions: np.ndarray,
    placements: np.ndarray,
    rot_base: np.ndarray,
    trans_base: np.ndarray,
    base_jexp: np.ndarray,
    segment_parent: np.ndarray,
    segment_axis: np.ndarray,
    marker_joint: np.ndarray,
    link_rot: np.ndarray,
    kind: np.ndarray,
    which: np.ndarray,
    n_columns: np.ndarray,
    u: np.ndarray,
) -> None:
    """The non-zero columns u (M, 3, K) of each marker's d h / d [q | p] (what `MarkerModel.param_jacobian` gives for p).

    Column k of marker i is `kind[i, k]`, of index `which[i, k]`:
    Q_COLUMN: jac[i, :, which] (d h / d q, LOCAL_WORLD_ALIGNED); BASE_XYZ: the unit vector of a fixed
    base's position; BASE_ROTATION: -R_base [root_i]x Jexp3(r)[:, which] (root_i the marker in the
    root frame, r the base's rotation vector, Jexp3(r) in `base_jexp`); SEGMENT: R_base R_parent
    axis, the segment's parent joint `segment_parent[which]` and axis (in that joint's frame)
    `segment_axis[which]`; OFFSET: column `which` of R_base R_joint R_link, the marker's link.

    Args:
        jac: d positions / d q (M, 3, nv); positions (M, 3) [m] at the same pose.
        placements: Joint placements (n_joints, 12) (column-major rotation, translation) at that pose.
        rot_base, trans_base: world_R_root (3, 3), world_p_root (3,) [m]; base_jexp (3, 3).
        marker_joint: Joint of each marker (M,); link_rot: the marker link's rotation in it (M, 3, 3).
        n_columns: Columns used per marker (M,).
    """
    for i in range(positions.shape[0]):
        pl = placements[marker_joint[i]]
        for k in range(n_columns[i]):
            w = which[i, k]
            kd = kind[i, k]
            if kd == Q_COLUMN:
                for r in range(3):
                    u[i, r, k] = jac[i, r, w]
            elif kd == BASE_XYZ:
                for r in range(3):
                    u[i, r, k] = 1.0 if r == w else 0.0
            elif kd == BASE_ROTATION:  # -R [root]x e, e = Jexp3[:, w], root = R' (position - t)
                d0, d1, d2 = positions[i, 0] - trans_base[0], positions[i, 1] - trans_base[1], positions[i, 2] - trans_base[2]
                x0 = rot_base[0, 0] * d0 + rot_base[1, 0] * d1 + rot_base[2, 0] * d2
                x1 = rot_base[0, 1] * d0 + rot_base[1, 1] * d1 + rot_base[2, 1] * d2
                x2 = rot_base[0, 2] * d0 + rot_base[1, 2] * d1 + rot_base[2, 2] * d2
                e0, e1, e2 = base_jexp[0, w], base_jexp[1, w], base_jexp[2, w]
                c0, c1, c2 = x1 * e2 - x2 * e1, x2 * e0 - x0 * e2, x0 * e1 - x1 * e0
                for r in range(3):
                    u[i, r, k] = -(rot_base[r, 0] * c0 + rot_base[r, 1] * c1 + rot_base[r, 2] * c2)
            else:
                if kd == SEGMENT:
                    parent = placements[segment_parent[w]]
                    a0, a1, a2 = segment_axis[w, 0], segment_axis[w, 1], segment_axis[w, 2]
                else:  # OFFSET: the link rotation's column w
                    parent = pl
                    a0, a1, a2 = link_rot[i, 0, w], link_rot[i, 1, w], link_rot[i, 2, w]
                v0 = parent[0] * a0 + parent[3] * a1 + parent[6] * a2
                v1 = parent[1] * a0 + parent[4] * a1 + parent[7] * a2
                v2 = parent[2] * a0 + parent[5] * a1 + parent[8] * a2
                for r in range(3):
                    u[i, r, k] = rot_base[r, 0] * v0 + rot_base[r, 1] * v1 + rot_base[r, 2] * v2


@_jit
def predict_cross(cov: np.ndarray, cross: np.ndarray, dt: float, max_variance: np.ndarray, q_std: np.ndarray) -> None:
    """C <- F C over dt [s] (F per coordinate [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]), P_xx already predicted.

    A coordinate whose q variance passes `max_variance` (nv,) has its rows and columns of P_xx
    (3 nv, 3 nv) and its rows of C (3 nv, F) scaled together (`predict_state`'s cap); q_std (nv,)
    gets the std of q.
    """
    nv = q_std.shape[0]
    h = 0.5 * dt * dt
    for k in range(nv):
        for c in range(cross.shape[1]):
            cross[k, c] += dt * cross[nv + k, c] + h * cross[2 * nv + k, c]
            cross[nv + k, c] += dt * cross[2 * nv + k, c]
    for k in range(nv):
        if cov[k, k] > max_variance[k]:
            f = np.sqrt(max_variance[k] / cov[k, k])
            scale_coordinate(cov, nv, k, f)
            for b in range(3):
                for c in range(cross.shape[1]):
                    cross[b * nv + k, c] *= f
        q_std[k] = np.sqrt(cov[k, k])


@_jit
def _measured_rows(cov: np.ndarray, cross: np.ndarray, p_cov: np.ndarray, nv: int) -> np.ndarray:
    """The rows [q | p] (nv + F, 3 nv + F) of the joint covariance over [x | p]."""
    x, nf = cov.shape[0], p_cov.shape[0]
    pm = np.empty((nv + nf, x + nf))
    for j in range(nv):
        for c in range(x):
            pm[j, c] = cov[j, c]
        for c in range(nf):
            pm[j, x + c] = cross[j, c]
    for a in range(x):
        for b in range(nf):
            pm[nv + b, a] = cross[a, b]
    for b in range(nf):
        for c in range(nf):
            pm[nv + b, x + c] = p_cov[b, c]
    return pm


@_jit
def _row_times(pm: np.ndarray, hv: np.ndarray, hj: np.ndarray, n: int, out: np.ndarray) -> None:
    """out[:N] = h P[m, :] for one measurement row h, its n non-zeros hv at measured indices hj (the columns of pm)."""
    width = pm.shape[1]
    for c in range(width):
        out[c] = 0.0
    for k in range(n):
        v = hv[k]
        row = pm[hj[k]]
        for c in range(width):
            out[c] += v * row[c]


@_jit
def _cross_term(g: np.ndarray, r: int, hv: np.ndarray, hs: np.ndarray, n: int) -> float:
    """(H P[m, :])_r h_s' for row r of g = H P[m, :] and a measurement row h_s (n non-zeros hv at state indices hs)."""
    acc = 0.0
    gr = g[r]
    for k in range(n):
        acc += gr[hs[k]] * hv[k]
    return acc


@_jit
def _downdate(cov: np.ndarray, cross: np.ndarray, p_cov: np.ndarray, w: np.ndarray, n: int, refine: bool) -> None:
    """P_xx -= Wx' Wx, C -= Wx' Wp and (refine) Σ_pp -= Wp' Wp from the first n rows of w = [Wx | Wp | ...], symmetrised.

    BLAS products at every size (explicit loops lose here even on the index finger: short rows).
    """
    x, nf = cov.shape[0], p_cov.shape[0]
    wx = np.ascontiguousarray(w[:n, :x])
    wp = np.ascontiguousarray(w[:n, x : x + nf])
    cov -= wx.T @ wx
    cross -= wx.T @ wp
    _symmetrise(cov)
    if refine:
        p_cov -= wp.T @ wp
        _symmetrise(p_cov)


@_jit
def _forward_solve(lower: np.ndarray, b: np.ndarray, n: int) -> None:
    """b[:n] <- L⁻¹ b[:n] in place, L the lower triangle of lower (n, n), row by row."""
    for r in range(n):
        br = b[r]
        for k in range(r):
            f = lower[r, k]
            bk = b[k]
            for c in range(b.shape[1]):
                br[c] -= f * bk[c]
        inv = 1.0 / lower[r, r]
        for c in range(b.shape[1]):
            br[c] *= inv


@_jit
def _symmetrise(a: np.ndarray) -> None:
    """a <- (a + a') / 2 in place."""
    for r in range(a.shape[0]):
        for c in range(r):
            v = 0.5 * (a[r, c] + a[c, r])
            a[r, c] = v
            a[c, r] = v


@_jit
def consider_update(
    cov: np.ndarray,
    cross: np.ndarray,
    p_cov: np.ndarray,
    va: np.ndarray,
    u: np.ndarray,
    cols: np.ndarray,
    n_columns: np.ndarray,
    frame: np.ndarray,
    positions: np.ndarray,
    variance: np.ndarray,
    gate: float,
    coupling: np.ndarray,
    coupling_residual: np.ndarray,
    coupling_variance: np.ndarray,
    refine: bool,
    dq: np.ndarray,
    dp: np.ndarray,
    used: np.ndarray,
    gated: np.ndarray,
    q_std: np.ndarray,
) -> tuple[float, int, int, float]:
    """The gated measurement update of the state [x | p] whose markers see q and p (H = [dh/dq, 0, 0, dh/dp]).

    Each visible marker is gated on r_i' S_i⁻¹ r_i, S_i = u_i P_mm u_i' + σ_i² I (P_mm the [q | p]
    block). With the used markers' and the couplings' rows: G = H P[m, :] = cov(y, [x | p]),
    S = G[:, m] H' + R = L L', W = L⁻¹ G, w = L⁻¹ r; the correction is W' w; P_xx -= Wx' Wx,
    C -= Wx' Wp and, when `refine`, Σ_pp -= Wp' Wp (else p is held: Schmidt–Kalman).

    Args:
        cov, cross, p_cov: P_xx (3 nv, 3 nv), C (3 nv, F), Σ_pp (F, F), updated in place.
        va: [qd | qdd] (2 nv,), corrected in place.
        u, cols, n_columns: Marker i's non-zero Jacobian columns u[i, :, :n_columns[i]] (M, 3, K) at measured
            indices cols[i] (M, K) (q coordinate j < nv, parameter j - nv after).
        frame: Measured positions (M, 3) [m], NaN rows are missing markers; positions: predicted (M, 3) [m].
        variance: Marker noise variance (M,) [m²]; gate: chi-square threshold (3 dof).
        coupling, coupling_residual, coupling_variance: Soft priors on q, as `gated_update`'s.
        dq, dp: Output corrections of q (nv,) and p (F,) (dp zero unless `refine`).
        used, gated: Output masks (M,); q_std: output std of q (nv,).

    Returns:
        (NIS of the used rows, markers used, markers gated, log det S); markers used is -1 if the
        frame holds an inf, -2 if S is not positive definite (nothing is changed then).
    """
    n_markers = u.shape[0]
    for i in range(n_markers):
        for r in range(3):
            if np.isinf(frame[i, r]):
                return 0.0, -1, 0, 0.0
    residual = frame - positions
    nv, x, nf = dq.shape[0], cov.shape[0], p_cov.shape[0]
    big = x + nf
    n_c = coupling.shape[0]
    pm = _measured_rows(cov, cross, p_cov, nv)
    rows_max = 3 * n_markers + n_c
    width = max(cols.shape[1], nv)
    g = np.empty((rows_max, big + 1))  # [G | r], whitened in place to [W | w]
    hv = np.empty((rows_max, width))  # each row of H: its non-zeros and their measured indices
    hj = np.empty((rows_max, width), np.int64)
    hs = np.empty((rows_max, width), np.int64)  # the same as indices into the state [x | p]
    hn = np.empty(rows_max, np.int64)
    noise = np.empty(rows_max)
    s3 = np.empty((3, 3))
    row, n_used, n_gated = 0, 0, 0
    for i in range(n_markers):
        used[i] = False
        gated[i] = False
        if np.isnan(residual[i, 0]) or np.isnan(residual[i, 1]) or np.isnan(residual[i, 2]):
            continue
        for r in range(3):
            hn[row + r] = n_columns[i]
            for k in range(n_columns[i]):
                j = cols[i, k]
                hv[row + r, k] = u[i, r, k]
                hj[row + r, k] = j
                hs[row + r, k] = j if j < nv else x + j - nv
            _row_times(pm, hv[row + r], hj[row + r], n_columns[i], g[row + r])
            g[row + r, big] = residual[i, r]
            noise[row + r] = variance[i]
        for r in range(3):
            for c in range(r + 1):
                s3[r, c] = _cross_term(g, row + r, hv[row + c], hs[row + c], n_columns[i])
            s3[r, r] += variance[i]
        if _mahalanobis3(s3, residual[i]) > gate:
            gated[i] = True
            n_gated += 1
            continue
        used[i] = True
        n_used += 1
        row += 3
    for k in range(nf):
        dp[k] = 0.0
    if n_used == 0:
        _hand_out(cov, va, np.zeros(x), dq, q_std)
        return 0.0, 0, n_gated, 0.0
    for j in range(n_c):
        hn[row] = nv
        for a in range(nv):
            hv[row, a] = coupling[j, a]
            hj[row, a] = a
            hs[row, a] = a
        _row_times(pm, hv[row], hj[row], nv, g[row])
        g[row, big] = coupling_residual[j]
        noise[row] = coupling_variance[j]
        row += 1
    n = row
    s = np.empty((n, n))  # the lower triangle of S, then of its Cholesky factor L
    for r in range(n):
        for c in range(r + 1):
            s[r, c] = _cross_term(g, r, hv[c], hs[c], hn[c])
        s[r, r] += noise[r]
    for c in range(n):
        d = s[c, c]
        for k in range(c):
            d -= s[c, k] * s[c, k]
        if not d > 0.0:
            return 0.0, -2, n_gated, 0.0
        s[c, c] = np.sqrt(d)
        for r in range(c + 1, n):
            acc = s[r, c]
            for k in range(c):
                acc -= s[r, k] * s[c, k]
            s[r, c] = acc / s[c, c]
    logdet = 0.0
    for r in range(n):
        logdet += 2.0 * np.log(s[r, r])
    _forward_solve(s, g, n)  # [W | w] = L⁻¹ [G | r]
    nis = 0.0
    for r in range(n):
        nis += g[r, big] * g[r, big]
    dz = np.zeros(big)  # W' w
    for r in range(n):
        wr = g[r, big]
        for c in range(big):
            dz[c] += wr * g[r, c]
    _downdate(cov, cross, p_cov, g, n, refine)
    if refine:
        for a in range(nf):
            dp[a] = dz[x + a]
    _hand_out(cov, va, dz, dq, q_std)
    return nis, n_used, n_gated, logdet
