"""The MAP problem of the joint solve: its residuals and Jacobian blocks (`_Problem`) and its whitened variables (`_Preconditioned`).

The analytic Jacobian is a sparse CSR matrix: a frame's rows touch only its own pose and p, so an
iteration costs linear time in N; the index arrays are built once per pass, evaluations only fill
values. In the whitened variables each pose follows the parameters the way its own best fit does
and is scaled by its own curvature, the unbounded parameters are whitened by the posterior, so the
normal matrix is the identity but for the few bounded parameters.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import scipy.linalg
import scipy.sparse

from ..body.model import MarkerModel
from .poses import Couplings, fit_poses, integrate_poses, limited_joints, marker_positions

Array = npt.NDArray[np.float64]

_ON_LIMIT = 1e-9  # a pose coordinate this close to a joint limit is on it


def _tangent_is_not_identity(model: MarkerModel) -> bool:
    """True when some joint's q ⊕ v has a Jacobian in v other than the identity (free flyer, planar)."""
    rng = np.random.default_rng(1)
    q = model.random_configuration(rng)
    v = rng.normal(0.0, 0.3, model.nv)
    return not np.allclose(pin.dIntegrate(model.pin_model, q, v, pin.ARG1), np.eye(model.nv), atol=1e-12)


class _Problem:
    """Residuals and Jacobian blocks of the MAP problem over x = [v_1 .. v_N, p_free].

    Rows: observation k (marker m_k seen in frame f_k) owns 3, scaled by sqrt(w_k) / σ_m; then
    each frame's n_c coupling rows (`poses.Couplings`), which touch only its own pose; then each
    free parameter's prior one. A pose is evaluated with its bounded joints clipped to their
    limits, so the cost is flat past a limit; `project` moves such coordinates back onto the limit
    between passes, which leaves the cost unchanged.
    """

    def __init__(self, model: MarkerModel, markers: Array, seeds: Array, free: npt.NDArray[np.int64]) -> None:
        self.model = model
        self.markers = markers  # (N, M, 3) [m]
        self.seeds = seeds.copy()  # (N, nq)
        self.free = free
        self.n_frames, self.nv, self.n_params = len(seeds), model.nv, len(model.p)
        self.n_v = self.n_frames * self.nv
        self.prior = model.params.values.copy()
        self.p_held = model.p.copy()
        self.prior_rows = 1.0 / model.params.std[free]  # (n_free,) 1 / prior std
        self.visible: npt.NDArray[np.bool_] = ~np.any(np.isnan(markers), axis=2)  # (N, M)
        self.frame_of, self.marker_of = np.nonzero(self.visible)  # (K,) each
        self.target = markers[self.frame_of, self.marker_of]  # (K, 3) [m]
        self.inv_sigma = 1.0 / model.marker_std[self.marker_of]  # (K,) [1/m]
        self.weights = np.ones(len(self.frame_of))  # robust weights (K,)
        self.n_obs = len(self.frame_of)
        self.n_x = self.n_v + len(free)
        self.couplings = Couplings(model)
        self.n_rows = 3 * self.n_obs + self.n_frames * len(self.couplings) + len(free)
        self.needs_dintegrate = _tangent_is_not_identity(model)
        self.limit_q, self.limit_v = limited_joints(model)  # (L,) configuration and tangent indices
        self.limit_lo, self.limit_hi = model.lower[self.limit_q], model.upper[self.limit_q]

    # x <-> (p, q)

    def params(self, x: Array) -> Array:
        p = self.p_held.copy()
        p[self.free] = x[self.n_v :]
        return p

    def poses(self, x: Array) -> Array:
        """Configurations (N, nq): seed ⊕ v, bounded joints clipped to their limits."""
        qs = integrate_poses(self.model, self.seeds, x[: self.n_v].reshape(self.n_frames, self.nv))
        qs[:, self.limit_q] = np.clip(qs[:, self.limit_q], self.limit_lo, self.limit_hi)
        return qs

    def x0(self) -> Array:
        prm = self.model.params
        return np.concatenate([np.zeros(self.n_v), np.clip(self.p_held[self.free], prm.lower[self.free], prm.upper[self.free])])

    def held(self, x: Array, tolerance: float = 0.0) -> npt.NDArray[np.bool_]:
        """(N, nv) pose coordinates past a limit (by more than -tolerance): the cost does not see them move."""
        q = self.seeds[:, self.limit_q] + x[: self.n_v].reshape(self.n_frames, self.nv)[:, self.limit_v]
        held = np.zeros((self.n_frames, self.nv), dtype=bool)
        held[:, self.limit_v] = (q < self.limit_lo + tolerance) | (q > self.limit_hi - tolerance)
        return held

    def project(self, x: Array) -> Array:
        """x with every pose coordinate past a limit moved onto it (same cost)."""
        x = x.copy()
        v = x[: self.n_v].reshape(self.n_frames, self.nv)
        q = self.seeds[:, self.limit_q] + v[:, self.limit_v]
        v[:, self.limit_v] = np.clip(q, self.limit_lo, self.limit_hi) - self.seeds[:, self.limit_q]
        return x

    def reseed(self, x: Array, frames: npt.NDArray[np.int64], qs: Array) -> Array:
        """x with the poses of `frames` replaced by qs (n, nq): they become the seeds, their v zero."""
        self.seeds[frames] = qs
        x = x.copy()
        x[: self.n_v].reshape(self.n_frames, self.nv)[frames] = 0.0
        return x

    # evaluations

    def row_scale(self) -> Array:
        """sqrt(w_k) / σ_m per observation (K,)."""
        return np.sqrt(self.weights) * self.inv_sigma

    def frame_scale(self) -> Array:
        """sqrt(w) / σ_m per frame and marker (N, M), 0 where the marker is not seen."""
        out = np.zeros(self.visible.shape)
        out[self.frame_of, self.marker_of] = self.row_scale()
        return out

    def marker_residuals(self, x: Array) -> Array:
        """Unweighted 3-vector residuals h - y (K, 3) [m]."""
        self.model.set_params(self.params(x))
        return marker_positions(self.model, self.poses(x))[self.frame_of, self.marker_of] - self.target

    def coupling_residuals(self, x: Array) -> Array:
        """Whitened coupling residuals (N, n_c) of every frame's pose."""
        return self.couplings.residuals(self.poses(x))

    def prior_residuals(self, x: Array) -> Array:
        """Whitened prior residuals (n_free,) of the free parameters."""
        return (x[self.n_v :] - self.prior[self.free]) * self.prior_rows

    def residuals(self, x: Array) -> Array:
        """Every row (n_rows,): observations, couplings, parameter priors."""
        r_obs = self.marker_residuals(x) * self.row_scale()[:, None]
        return np.concatenate([r_obs.reshape(-1), self.coupling_residuals(x).reshape(-1), self.prior_residuals(x)])

    def frame_jacobians(self, x: Array, limits: bool = True) -> tuple[Array, Array]:
        """Scaled d r / d v_i (N, R, nv) and d r / d p_free (N, R, n_free) of every frame's R = 3M + n_c rows at x.

        A frame's rows: its 3M marker rows (zero where a marker is not seen), then its n_c
        coupling rows (no parameter in them). With `limits`, pose coordinates past a limit, and those
        on a limit that the data pushes outwards, have zero columns: the linear model the solver
        trusts never promises a decrease the clipped cost cannot give.
        """
        model = self.model
        n, m = self.n_frames, model.n_markers
        model.set_params(self.params(x))
        positions, jq, jp = model.batch_kinematics(self.poses(x))
        if self.needs_dintegrate:
            v = x[: self.n_v].reshape(n, self.nv)
            for i, (seed, vi) in enumerate(zip(self.seeds, v)):
                jq[i] = jq[i] @ pin.dIntegrate(model.pin_model, seed, vi, pin.ARG1)
        scale = np.repeat(self.frame_scale(), 3, axis=1)[:, :, None]  # (N, 3M, 1)
        jq = jq.reshape(n, 3 * m, self.nv) * scale
        jp = jp[..., self.free].reshape(n, 3 * m, len(self.free)) * scale
        n_c = len(self.couplings)
        if n_c:
            jq = np.concatenate([jq, np.broadcast_to(self.couplings.jacobian, (n, n_c, self.nv))], axis=1)
            jp = np.concatenate([jp, np.zeros((n, n_c, len(self.free)))], axis=1)
        if not limits:
            return jq, jp
        held = self.held(x)
        on_limit = self.held(x, tolerance=_ON_LIMIT) & ~held
        if on_limit.any():
            r = (np.nan_to_num(positions - self.markers).reshape(n, 3 * m, 1) * scale)[:, :, 0]
            if n_c:
                r = np.concatenate([r, self.coupling_residuals(x)], axis=1)
            gradient = (jq.transpose(0, 2, 1) @ r[:, :, None])[:, :, 0]  # d cost / d v (N, nv)
            q = self.seeds[:, self.limit_q] + x[: self.n_v].reshape(n, self.nv)[:, self.limit_v]
            upper = q > 0.5 * (self.limit_lo + self.limit_hi)
            outwards = np.zeros_like(held)
            outwards[:, self.limit_v] = np.where(upper, gradient[:, self.limit_v] < 0, gradient[:, self.limit_v] > 0)
            held |= on_limit & outwards
        jq *= ~held[:, None, :]
        return jq, jp

    def normal_blocks(self, jq: Array, jp: Array) -> tuple[Array, Array, Array]:
        """Per-frame A_i = Jq'Jq (N, nv, nv), B_i = Jq'Jp (N, nv, n_free), and the data's Σ Jp'Jp (n_free, n_free)."""
        jq_t = jq.transpose(0, 2, 1)
        flat = jp.reshape(-1, len(self.free))
        return jq_t @ jq, jq_t @ jp, flat.T @ flat

    def information(self, x: Array) -> tuple[Array, Array]:
        """The Fisher information of the markers and couplings on p_free (n_free, n_free), poses
        eliminated (Schur complement), and each pose's variance given p (N, nv), diag(A_i^-1).

        A pose pushed against a joint limit counts as free all the same: what the markers tell,
        not what a limit adds (a limit reached by noise is no reliable information). A pose
        direction the frame does not see (eigenvalue of A_i below 1e-10 of its largest) tells p
        nothing, and its variance is huge (its eigenvalue floored there), not zero.
        """
        a, b, c = self.normal_blocks(*self.frame_jacobians(x, limits=False))
        lam, vec = np.linalg.eigh(a)  # (N, nv), (N, nv, nv)
        floor = 1e-10 * np.maximum(lam.max(axis=1, keepdims=True), 1e-300)
        inv = np.where(lam > floor, 1.0 / np.maximum(lam, floor), 0.0)
        a_pinv = (vec * inv[:, None, :]) @ vec.transpose(0, 2, 1)
        info = c - np.sum(b.transpose(0, 2, 1) @ a_pinv @ b, axis=0)
        pose_var = np.sum(vec**2 / np.maximum(lam, floor)[:, None, :], axis=2)
        return 0.5 * (info + info.T), pose_var

    def fit_poses(self, x: Array, frames: npt.NDArray[np.int64], q0: Array, iterations: int) -> tuple[Array, Array]:
        """Each of `frames` (B,) refitted from q0 (B, nq), the parameters of x held: poses (B, nq), costs (B,)."""
        self.model.set_params(self.params(x))
        return fit_poses(self.model, self.couplings, self.markers[frames], self.frame_scale()[frames], q0, iterations)

    def frame_costs(self, x: Array) -> Array:
        """Cost of each frame (N,) at x: markers 1/2 Σ w |r|² / σ² and couplings (what `fit_poses` minimises)."""
        r = self.marker_residuals(x) * self.row_scale()[:, None]
        markers = np.bincount(self.frame_of, np.sum(r**2, axis=1), minlength=self.n_frames)
        return 0.5 * (markers + np.sum(self.coupling_residuals(x) ** 2, axis=1))


class _Preconditioned:
    """The problem in whitened variables z = [u_1 .. u_N, w, b], x = x_ref + T z, a linear change made at x_ref.

    b are the free parameters with bounds (segment lengths), kept as they are so that their bounds
    stay box bounds; w whitens the other free parameters, which follow b the way the posterior
    says; u_i whitens frame i's pose, which follows the parameters the way its own fit does:

        p_w = p_w,ref + L^-T w - S_ww^-1 S_wb (b - b_ref)        (S_ww = L L')
        v_i = v_i,ref + A_i^-1/2 u_i - A_i^+ B_i (p - p_ref)

    (A_i = Jq'Jq, B_i = Jq'Jp of frame i over its marker and coupling rows; S the posterior
    information on p, poses eliminated). At x_ref the normal matrix is then the identity but for the small block of b, so LSMR needs a
    handful of iterations whatever N. A frame's rows touch only its own u_i and the parameters.
    """

    def __init__(self, problem: _Problem, x_ref: Array) -> None:
        self.problem = problem
        self.x_ref = x_ref.copy()
        n, nv, n_free = problem.n_frames, problem.nv, len(problem.free)
        prm = problem.model.params
        bounded = np.isfinite(prm.lower[problem.free]) | np.isfinite(prm.upper[problem.free])
        w, bb = np.flatnonzero(~bounded), np.flatnonzero(bounded)  # into p_free
        self.n_w, self.b_idx = w.size, bb
        a, b, c = problem.normal_blocks(*problem.frame_jacobians(x_ref))
        lam, vec = np.linalg.eigh(a)  # (N, nv), (N, nv, nv)
        seen = lam > 1e-9 * np.maximum(lam.max(axis=1, keepdims=True), 1e-300)
        inv_sqrt = np.where(seen, 1.0 / np.sqrt(np.where(seen, lam, 1.0)), 0.0)  # unseen pose directions stay put
        inv = np.where(seen, 1.0 / np.where(seen, lam, 1.0), 0.0)
        vec_t = vec.transpose(0, 2, 1)
        self.whiten = (vec * inv_sqrt[:, None, :]) @ vec_t  # A^-1/2 (N, nv, nv)
        self.follow = (vec * inv[:, None, :]) @ (vec_t @ b)  # A^+ B (N, nv, n_free)
        schur = c - np.sum(b.transpose(0, 2, 1) @ self.follow, axis=0)
        posterior = 0.5 * (schur + schur.T) + np.diag(problem.prior_rows**2)  # S (n_free, n_free)
        chol = np.linalg.cholesky(posterior[np.ix_(w, w)])
        follow_w = scipy.linalg.cho_solve((chol, True), posterior[np.ix_(w, bb)]) if w.size else np.zeros((0, bb.size))
        self.b_scale = np.sqrt(np.diag(np.linalg.inv(posterior))[bb])  # posterior std of b
        # dp / d[w, b] (n_free, n_free): how the parameters move with the new variables
        self.dp_dwb = np.zeros((n_free, n_free))
        self.dp_dwb[np.ix_(w, np.arange(w.size))] = scipy.linalg.solve_triangular(chol, np.eye(w.size), lower=True).T
        self.dp_dwb[np.ix_(w, w.size + np.arange(bb.size))] = -follow_w
        self.dp_dwb[bb, w.size + np.arange(bb.size)] = 1.0
        # CSR pattern: observation k's 3 rows and frame f's n_c coupling rows hold [u_f (nv), w, b];
        # the n_free prior rows [w, b]
        row_frames = np.concatenate([np.repeat(problem.frame_of, 3), np.repeat(np.arange(n), len(problem.couplings))])
        param_cols = n * nv + np.arange(n_free)
        cols = np.concatenate(
            [row_frames[:, None] * nv + np.arange(nv)[None, :], np.broadcast_to(param_cols, (len(row_frames), n_free))], axis=1
        )
        self.indices = np.concatenate([cols.reshape(-1), np.tile(param_cols, n_free)]).astype(np.int32)
        counts = np.concatenate([np.full(len(row_frames), nv + n_free), np.full(n_free, n_free)])
        self.indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.shape = (problem.n_rows, problem.n_x)

    def z0(self) -> Array:
        return np.concatenate([np.zeros(self.problem.n_v + self.n_w), self.x_ref[self.problem.n_v :][self.b_idx]])

    def bounds(self) -> tuple[Array, Array]:
        pr = self.problem
        prm = pr.model.params
        unbounded = np.full(pr.n_v + self.n_w, np.inf)
        return (
            np.concatenate([-unbounded, prm.lower[pr.free][self.b_idx]]),
            np.concatenate([unbounded, prm.upper[pr.free][self.b_idx]]),
        )

    def x_scale(self) -> Array:
        return np.concatenate([np.ones(self.problem.n_v + self.n_w), self.b_scale])

    def x(self, z: Array) -> Array:
        pr = self.problem
        n_v = pr.n_v
        wb = z[n_v:].copy()
        wb[self.n_w :] -= self.x_ref[n_v:][self.b_idx]  # b - b_ref
        dp = self.dp_dwb @ wb
        u = z[:n_v].reshape(pr.n_frames, pr.nv)
        v = self.x_ref[:n_v].reshape(pr.n_frames, pr.nv) + (self.whiten @ u[:, :, None])[:, :, 0] - self.follow @ dp
        return np.concatenate([v.reshape(-1), self.x_ref[n_v:] + dp])

    def residuals(self, z: Array) -> Array:
        return self.problem.residuals(self.x(z))

    def jacobian(self, z: Array) -> scipy.sparse.csr_matrix:
        """d r / d z, sparse (n_rows, N nv + n_free): per frame [Jq A^-1/2, (Jp - Jq A^+ B) dp/d[w, b]]."""
        pr = self.problem
        jq, jp = pr.frame_jacobians(self.x(z))  # (N, 3M + n_c, nv), (N, 3M + n_c, n_free)
        rows = np.concatenate([jq @ self.whiten, (jp - jq @ self.follow) @ self.dp_dwb], axis=2)
        n_marker_rows = 3 * pr.model.n_markers
        markers = rows[:, :n_marker_rows].reshape(pr.n_frames, pr.model.n_markers, 3, -1)[pr.frame_of, pr.marker_of]  # seen only
        prior = pr.prior_rows[:, None] * self.dp_dwb  # (n_free, n_free)
        data = np.concatenate([markers.reshape(-1), rows[:, n_marker_rows:].reshape(-1), prior.reshape(-1)])
        return scipy.sparse.csr_matrix((data, self.indices, self.indptr), shape=self.shape)
