"""Compiled measurement update: per-marker gating on the Mahalanobis distance, the information-form
update of the q block (explicit loops, or BLAS from `BLAS_MIN_NV` tangent coordinates up), persistent gating."""

from __future__ import annotations

import numpy as np

from .jit import _jit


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
