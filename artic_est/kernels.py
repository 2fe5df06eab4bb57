"""Compiled kernels (numba) for the per-step dense algebra: explicit loops beat BLAS on tiny matrices."""

from __future__ import annotations

import os

import numba
import numpy as np

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


def compiled() -> bool:
    """True when numba's on-disk cache of these kernels exists (False: the first use compiles, ~20 s)."""
    try:
        return os.path.exists(gated_update._cache._cache_file._index_path)  # type: ignore[attr-defined]  # numba's private cache, not in its types
    except AttributeError:  # another numba's cache layout: say nothing
        return True


@_jit
def marker_kinematics(
    placements: np.ndarray,
    jacobian: np.ndarray,
    marker_joint: np.ndarray,
    marker_local: np.ndarray,
    support: np.ndarray,
    rot_base: np.ndarray,
    trans_base: np.ndarray,
    positions: np.ndarray,
    jac_out: np.ndarray,
) -> None:
    """World positions and position Jacobians of every marker from one kinematics pass.

    Args:
        placements: Joint placements oMi of shape (n_joints, 12): column-major rotation, translation.
        jacobian: Pinocchio's data.J of shape (6, n_v), WORLD convention (linear first).
        marker_joint: Joint index of each marker, shape (M,).
        marker_local: Marker position in its joint's frame, shape (M, 3) [m].
        support: 1.0 where column k moves marker i, shape (M, n_v).
        rot_base: world_R_root (3, 3); trans_base: world_p_root (3,) [m] (identity for a floating base).
        positions: Output (M, 3) [m].
        jac_out: Output d position / d v of shape (M, 3, n_v), LOCAL_WORLD_ALIGNED, in [m/rad] or [-].
    """
    n_markers = marker_joint.shape[0]
    nv = jacobian.shape[1]
    for i in range(n_markers):
        pl = placements[marker_joint[i]]
        x0, x1, x2 = marker_local[i, 0], marker_local[i, 1], marker_local[i, 2]
        # root-frame position p = R x + t (R column-major in pl[0:9])
        p0 = pl[0] * x0 + pl[3] * x1 + pl[6] * x2 + pl[9]
        p1 = pl[1] * x0 + pl[4] * x1 + pl[7] * x2 + pl[10]
        p2 = pl[2] * x0 + pl[5] * x1 + pl[8] * x2 + pl[11]
        for r in range(3):
            positions[i, r] = rot_base[r, 0] * p0 + rot_base[r, 1] * p1 + rot_base[r, 2] * p2 + trans_base[r]
        for k in range(nv):
            if support[i, k] == 0.0:
                for r in range(3):
                    jac_out[i, r, k] = 0.0
                continue
            w0, w1, w2 = jacobian[3, k], jacobian[4, k], jacobian[5, k]
            # point velocity in the root frame: v + w x p
            d0 = jacobian[0, k] + w1 * p2 - w2 * p1
            d1 = jacobian[1, k] + w2 * p0 - w0 * p2
            d2 = jacobian[2, k] + w0 * p1 - w1 * p0
            for r in range(3):
                jac_out[i, r, k] = rot_base[r, 0] * d0 + rot_base[r, 1] * d1 + rot_base[r, 2] * d2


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
    n = cov.shape[0]
    dq = np.empty(nv)
    for k in range(nv):
        dq[k] = (va[k] + 0.5 * dt * va[nv + k]) * dt
        va[k] += va[nv + k] * dt
    predict_covariance(cov, dt, psd)
    for k in range(nv):
        if cov[k, k] > max_variance[k]:
            f = np.sqrt(max_variance[k] / cov[k, k])
            for b in range(3):
                idx = b * nv + k
                for c in range(n):
                    cov[idx, c] *= f
                    cov[c, idx] *= f
        q_std[k] = np.sqrt(cov[k, k])
    return dq


@_jit
def enforce_limits(
    q: np.ndarray, va: np.ndarray, q_index: np.ndarray, v_index: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> None:
    """Hold each bounded coordinate inside [lower, upper]; at a bound, no velocity or acceleration outwards.

    q_index, v_index (B,) map each bounded one-coordinate joint to q (nq,) and tangent (nv,) entries.
    """
    nv = va.shape[0] // 2
    for b in range(q_index.shape[0]):
        i, k = q_index[b], v_index[b]
        if q[i] < lower[b]:
            q[i] = lower[b]
            va[k] = max(va[k], 0.0)
            va[nv + k] = max(va[nv + k], 0.0)
        elif q[i] > upper[b]:
            q[i] = upper[b]
            va[k] = min(va[k], 0.0)
            va[nv + k] = min(va[nv + k], 0.0)


@_jit
def advance_euclidean(
    q: np.ndarray, dq: np.ndarray, va: np.ndarray, q_index: np.ndarray, v_index: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """q + dq as a new array, inside the limits (`enforce_limits`): pin.integrate for a model with nq == nv."""
    out = q + dq
    enforce_limits(out, va, q_index, v_index, lower, upper)
    return out


@_jit
def persistent_gating(gated_since: np.ndarray, used: np.ndarray, gated: np.ndarray, t: float) -> float:
    """Track since when [s] each marker has been gated without a break; returns the longest such run [s].

    A marker used resets its run; a missing one leaves it as it is.
    """
    longest = 0.0
    for i in range(gated_since.shape[0]):
        if used[i]:
            gated_since[i] = np.inf
        elif gated[i]:
            if gated_since[i] == np.inf:
                gated_since[i] = t
            longest = max(longest, t - gated_since[i])
    return longest


@_jit
def _solve_in_place(a: np.ndarray, b: np.ndarray) -> None:
    """Solve a x = b for x by Gaussian elimination with partial pivoting; a (n, n) and b (n, k) are overwritten, b holds x."""
    n = a.shape[0]
    k = b.shape[1]
    for col in range(n):
        pivot = col
        best = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > best:
                best = abs(a[r, col])
                pivot = r
        if pivot != col:
            for c in range(n):
                a[col, c], a[pivot, c] = a[pivot, c], a[col, c]
            for c in range(k):
                b[col, c], b[pivot, c] = b[pivot, c], b[col, c]
        inv = 1.0 / a[col, col]
        for r in range(col + 1, n):
            f = a[r, col] * inv
            if f != 0.0:
                for c in range(col + 1, n):
                    a[r, c] -= f * a[col, c]
                for c in range(k):
                    b[r, c] -= f * b[col, c]
    for col in range(n - 1, -1, -1):
        inv = 1.0 / a[col, col]
        for c in range(k):
            acc = b[col, c]
            for r in range(col + 1, n):
                acc -= a[col, r] * b[r, c]
            b[col, c] = acc * inv


@_jit
def _mahalanobis3(s: np.ndarray, r: np.ndarray) -> float:
    """r' s⁻¹ r for a symmetric positive definite 3x3 s, by its Cholesky factor."""
    l00 = np.sqrt(s[0, 0])
    l10 = s[1, 0] / l00
    l20 = s[2, 0] / l00
    l11 = np.sqrt(s[1, 1] - l10 * l10)
    l21 = (s[2, 1] - l20 * l10) / l11
    l22 = np.sqrt(s[2, 2] - l20 * l20 - l21 * l21)
    y0 = r[0] / l00
    y1 = (r[1] - l10 * y0) / l11
    y2 = (r[2] - l20 * y0 - l21 * y1) / l22
    return y0 * y0 + y1 * y1 + y2 * y2


@_jit
def _innovation3(jac: np.ndarray, cov: np.ndarray, variance: float, i: int, t: np.ndarray, s: np.ndarray) -> None:
    """Marker i's innovation covariance s (3, 3) = J_i P_qq J_i' + σ² I, through t (3, nv) = J_i P_qq (both written)."""
    nv = jac.shape[2]
    for r in range(3):  # t = J_i P_qq
        for c in range(nv):
            acc = 0.0
            for k in range(nv):
                acc += jac[i, r, k] * cov[k, c]
            t[r, c] = acc
    for r in range(3):  # s = t J_i' + σ² I
        for c in range(r + 1):
            acc = 0.0
            for k in range(nv):
                acc += t[r, k] * jac[i, c, k]
            s[r, c] = acc
            s[c, r] = acc
        s[r, r] += variance


@_jit
def _hand_out(cov: np.ndarray, va: np.ndarray, dx: np.ndarray, dq: np.ndarray, q_std: np.ndarray) -> None:
    """Split a correction dx (3 nv,): its q part into dq (applied with pin.integrate), the rest added to va; q_std from P."""
    nv = dq.shape[0]
    for k in range(nv):
        dq[k] = dx[k]
        q_std[k] = np.sqrt(cov[k, k])
    for k in range(2 * nv):
        va[k] += dx[nv + k]


BLAS_MIN_NV = 14  # from this many tangent coordinates up, BLAS products beat explicit loops (measured: loops win at 12, BLAS at 16)


@_jit
def _update_blas(
    cov: np.ndarray,
    va: np.ndarray,
    jac: np.ndarray,
    residual: np.ndarray,
    variance: np.ndarray,
    gate: float,
    coupling: np.ndarray,
    coupling_residual: np.ndarray,
    coupling_variance: np.ndarray,
    dq: np.ndarray,
    used: np.ndarray,
    gated: np.ndarray,
    q_std: np.ndarray,
) -> tuple[float, int, int, float]:
    """`gated_update` for larger models: the same algebra with matrix products handed to BLAS."""
    n_markers, _, nv = jac.shape
    visible = np.zeros(n_markers, np.bool_)
    for i in range(n_markers):
        used[i] = False
        gated[i] = False
        visible[i] = not (np.isnan(residual[i, 0]) or np.isnan(residual[i, 1]) or np.isnan(residual[i, 2]))
    index = np.flatnonzero(visible)
    n_visible = index.shape[0]
    jv = np.empty((3 * n_visible, nv))
    for a in range(n_visible):
        for r in range(3):
            jv[3 * a + r] = jac[index[a], r]
    p_qq = np.ascontiguousarray(cov[:nv, :nv])
    t = jv @ p_qq  # (3 m, nv)
    s = np.empty((3, 3))
    keep = np.zeros(n_visible, np.bool_)
    n_gated = 0
    for a in range(n_visible):
        i = index[a]
        for r in range(3):
            for c in range(r + 1):
                acc = 0.0
                for k in range(nv):
                    acc += t[3 * a + r, k] * jv[3 * a + c, k]
                s[r, c] = acc
                s[c, r] = acc
            s[r, r] += variance[i]
        if _mahalanobis3(s, residual[i]) > gate:
            gated[i] = True
            n_gated += 1
        else:
            used[i] = True
            keep[a] = True
    n_used = int(keep.sum())
    if n_used == 0:
        _hand_out(cov, va, np.zeros(cov.shape[0]), dq, q_std)
        return 0.0, 0, n_gated, 0.0
    n_c = coupling.shape[0]
    rows = 3 * n_used + n_c
    ju = np.empty((rows, nv))  # whitened Jacobian of the used markers and couplings
    ru = np.empty(rows)
    row = 0
    for a in range(n_visible):
        if keep[a]:
            sd = np.sqrt(variance[index[a]])
            for r in range(3):
                ju[row] = jv[3 * a + r] / sd
                ru[row] = residual[index[a], r] / sd
                row += 1
    for j in range(n_c):
        sd = np.sqrt(coupling_variance[j])
        ju[row] = coupling[j] / sd
        ru[row] = coupling_residual[j] / sd
        row += 1
    lam = ju.T @ ju
    eta = ju.T @ ru
    rhs = np.empty((nv, nv + 1))
    rhs[:, :nv] = lam
    rhs[:, nv] = eta
    w_mat = np.eye(nv) + lam @ p_qq
    sol = np.linalg.solve(w_mat, rhs)  # [G Λ | G η]
    logdet = np.linalg.slogdet(w_mat)[1]
    for a in range(n_visible):
        if keep[a]:
            logdet += 3.0 * np.log(variance[index[a]])
    for j in range(n_c):
        logdet += np.log(coupling_variance[j])
    a_mat = np.ascontiguousarray(cov[:, :nv])
    g_eta = np.ascontiguousarray(sol[:, nv])
    dx = a_mat @ g_eta
    nis = ru @ ru - eta @ dx[:nv]
    n_mat = a_mat @ np.ascontiguousarray(sol[:, :nv])
    cov -= n_mat @ a_mat.T
    n = cov.shape[0]
    for r in range(n):
        for c in range(r + 1, n):
            value = 0.5 * (cov[r, c] + cov[c, r])
            cov[r, c] = value
            cov[c, r] = value
    _hand_out(cov, va, dx, dq, q_std)
    return nis, n_used, n_gated, logdet


@_jit
def gated_update(
    cov: np.ndarray,
    va: np.ndarray,
    jac: np.ndarray,
    frame: np.ndarray,
    positions: np.ndarray,
    variance: np.ndarray,
    gate: float,
    coupling: np.ndarray,
    coupling_residual: np.ndarray,
    coupling_variance: np.ndarray,
    dq: np.ndarray,
    used: np.ndarray,
    gated: np.ndarray,
    q_std: np.ndarray,
) -> tuple[float, int, int, float]:
    """Measurement update of the [q, qd, qdd] covariance from the visible, gate-passing markers.

    The markers see only q, so the update is written in information form on the q block:
    Λ = Σ Jᵢ'Jᵢ/σᵢ², η = Σ Jᵢ'rᵢ/σᵢ², G = (I + Λ P_qq)⁻¹, dx = P[:, q] G η,
    P <- P - P[:, q] G Λ P[q, :] (the Woodbury form of the Kalman update: no (3M)² innovation
    matrix, cost ~ nv³ + nv² M). Each marker is first gated on its own Mahalanobis distance
    rᵢ'(Jᵢ P_qq Jᵢ' + σᵢ² I)⁻¹rᵢ. The result is symmetrised.

    Args:
        cov: Covariance (3 nv, 3 nv), updated in place.
        va: [qd | qdd] (2 nv,), corrected in place.
        jac: d marker / d q at the predicted q, shape (M, 3, nv).
        frame: Measured positions (M, 3) [m]; NaN rows are missing markers.
        positions: Predicted positions (M, 3) [m].
        variance: Marker noise variance (M,) [m²].
        gate: Chi-square threshold (3 dof) on the squared Mahalanobis distance.
        coupling: Soft linear priors on q, rows c (n_c, nv): c δq ≈ coupling_residual (n_c,)
            with variance (n_c,); applied with the markers (never alone), counted in the NIS.
        dq: Output correction of q (nv,), to apply with pin.integrate.
        used, gated: Output masks (M,).
        q_std: Output std of q after the update (nv,).

    Returns:
        (NIS of the used markers, markers used, markers gated, log det of their innovation
        covariance S); markers used is -1 if the frame holds an inf (nothing is changed then).
    """
    n_markers, _, nv = jac.shape
    for i in range(n_markers):
        for r in range(3):
            if np.isinf(frame[i, r]):
                return 0.0, -1, 0, 0.0
    residual = frame - positions
    if nv >= BLAS_MIN_NV:
        return _update_blas(
            cov, va, jac, residual, variance, gate, coupling, coupling_residual, coupling_variance, dq, used, gated, q_std
        )
    n = cov.shape[0]
    dx = np.zeros(n)
    n_gated = 0
    lam = np.zeros((nv, nv))
    eta = np.zeros(nv)
    rr = 0.0
    n_used = 0
    t = np.empty((3, nv))
    s = np.empty((3, 3))
    for i in range(n_markers):
        used[i] = False
        gated[i] = False
        if np.isnan(residual[i, 0]) or np.isnan(residual[i, 1]) or np.isnan(residual[i, 2]):
            continue
        _innovation3(jac, cov, variance[i], i, t, s)
        if _mahalanobis3(s, residual[i]) > gate:
            gated[i] = True
            n_gated += 1
            continue
        used[i] = True
        n_used += 1
        w = 1.0 / variance[i]
        for a in range(nv):
            for r in range(3):
                ja = jac[i, r, a] * w
                eta[a] += ja * residual[i, r]
                for b in range(a, nv):
                    lam[a, b] += ja * jac[i, r, b]
        for r in range(3):
            rr += residual[i, r] * residual[i, r] * w
    if n_used == 0:
        _hand_out(cov, va, np.zeros(cov.shape[0]), dq, q_std)
        return 0.0, 0, n_gated, 0.0
    for j in range(coupling.shape[0]):
        w = 1.0 / coupling_variance[j]
        rr += coupling_residual[j] * coupling_residual[j] * w
        for a in range(nv):
            ca = coupling[j, a] * w
            eta[a] += ca * coupling_residual[j]
            for b in range(a, nv):
                lam[a, b] += ca * coupling[j, b]
    for a in range(nv):
        for b in range(a):
            lam[a, b] = lam[b, a]
    # w_mat = I + Λ P_qq ; rhs = [Λ | η] -> [G Λ | G η]
    w_mat = np.empty((nv, nv))
    rhs = np.empty((nv, nv + 1))
    for r in range(nv):
        for c in range(nv):
            acc = 0.0
            for k in range(nv):
                acc += lam[r, k] * cov[k, c]
            w_mat[r, c] = acc + (1.0 if r == c else 0.0)
            rhs[r, c] = lam[r, c]
        rhs[r, nv] = eta[r]
    _solve_in_place(w_mat, rhs)
    logdet = 0.0  # log det S = log det R + log det(I + Λ P_qq) (matrix determinant lemma)
    for k in range(nv):
        logdet += np.log(abs(w_mat[k, k]))
    for i in range(n_markers):
        if used[i]:
            logdet += 3.0 * np.log(variance[i])
    for j in range(coupling.shape[0]):
        logdet += np.log(coupling_variance[j])
    nis = rr
    for r in range(n):  # dx = P[:, q] G η ; NIS = r'R⁻¹r - η' P_qq G η
        acc = 0.0
        for k in range(nv):
            acc += cov[r, k] * rhs[k, nv]
        dx[r] = acc
        if r < nv:
            nis -= eta[r] * acc
    a_mat = cov[:, :nv].copy()  # P[:, q], read while P is overwritten
    n_mat = np.empty((n, nv))  # P[:, q] G Λ
    for r in range(n):
        for c in range(nv):
            acc = 0.0
            for k in range(nv):
                acc += a_mat[r, k] * rhs[k, c]
            n_mat[r, c] = acc
    for r in range(n):  # P <- P - (P[:, q] G Λ) P[q, :]
        for c in range(r, n):
            acc = 0.0
            for k in range(nv):
                acc += n_mat[r, k] * a_mat[c, k]
            value = 0.5 * (cov[r, c] + cov[c, r]) - acc
            cov[r, c] = value
            cov[c, r] = value
    _hand_out(cov, va, dx, dq, q_std)
    return nis, n_used, n_gated, logdet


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
