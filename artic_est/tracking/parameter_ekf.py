"""The filter with the model's uncertainty in its state: consider (Schmidt–Kalman) or refine (augmented) parameters.

`ParameterEKF` is a `JerkEKF` whose state also holds the model's free parameters p (P_f,), which
are constant (no process noise): mean [q, qd, qdd | p], covariance

    [[P_xx (3 nv, 3 nv), C (3 nv, P_f)],
     [C',                Σ_pp (P_f, P_f)]],

Σ_pp starting at the calibration's posterior covariance. The markers see q and p
(H = [dh/dq, 0, 0, dh/dp]), so every gate and gain accounts for what the calibration left
uncertain, and the reported q_std and q_cov (the q block of the augmented covariance) include it:
a marker offset known to ±2 mm widens the angles it decides, instead of biasing them unseen.

- `refine=False` (consider): p stays at the calibrated values; only P_xx and C are updated
  (Schmidt). The q covariance is that of the filter given a model known to Σ_pp.
- `refine=True`: p is estimated too (the augmented-state EKF), so the model keeps learning while
  a live stream is tracked. Linearised at its moving estimate, it can lock in: from a 20-frame
  calibration, or on the lone distal marker's length (2-5 mm of drift even from the truth). On a
  file, `calibration.refine.refine_on_recording` (the filter-likelihood fit) is the
  consistent way to learn p from the recording; this one is for a stream.

Cost: the update is dense on [q | p] (nv + P_f), in numpy: about 250 µs per index-finger frame
(4 + 29), ~11× the plain filter's cycle.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import TrackingError
from .ekf import Estimate, JerkEKF

Array = npt.NDArray[np.float64]


def parameter_covariance(model: MarkerModel) -> Array:
    """The covariance (P, P) of the model's parameters: its calibration posterior, else its prior (diag std²)."""
    cov = model.param_covariance
    return np.diag(model.params.std**2) if cov is None else cov


class ParameterEKF(JerkEKF):
    """A JerkEKF that carries the uncertainty of the model's free parameters (consider) or estimates them (refine).

    Args:
        model: The (calibrated) model; the filter keeps a private copy.
        covariance: Covariance (P, P) of the parameters (`model.params.names` order); default
            `parameter_covariance(model)`. Parameters with zero variance are held.
        refine: Estimate the parameters online (True) or only account for their uncertainty (False).
        **options: As `JerkEKF` (no `record`: the smoother does not take parameter states).
    """

    def __init__(self, model: MarkerModel, covariance: npt.ArrayLike | None = None, refine: bool = False, **options) -> None:
        if options.get("record"):
            raise TrackingError("record: the smoother does not take parameter states; smooth with JerkEKF on the refined model")
        super().__init__(model.with_params(model.p), **options)
        cov = parameter_covariance(model) if covariance is None else np.asarray(covariance, dtype=float)
        n = len(model.p)
        if cov.shape != (n, n) or not np.all(np.isfinite(cov)):
            raise TrackingError(
                f"covariance: shape {cov.shape} is not ({n}, {n}) finite values, one row per parameter {list(model.params.names)}"
            )
        self.refine = refine
        self.free = np.flatnonzero(np.diag(cov) > 0)
        self.p_cov = 0.5 * (cov + cov.T)[np.ix_(self.free, self.free)]  # Σ_pp (P_f, P_f)
        self.cross = np.zeros((3 * self.nv, len(self.free)))  # C = cov(x, p)
        self._lower, self._upper = model.params.lower[self.free], model.params.upper[self.free]
        self._dp = np.zeros(len(self.free))
        self._measured = np.r_[: self.nv, 3 * self.nv : 3 * self.nv + len(self.free)]  # [q | p] in the state
        self._cap = self._max_variance  # applied here, to C's rows as well (the kernel would scale P_xx alone)
        self._max_variance = np.full(self.nv, np.inf)

    @property
    def params(self) -> Array:
        """The current parameters (P,) (the calibrated ones unless `refine`)."""
        return self.model.p.copy()

    @property
    def params_std(self) -> Array:
        """Std (P,) of the parameters now (0 for held ones)."""
        std = np.zeros(len(self.model.p))
        std[self.free] = np.sqrt(np.maximum(np.diag(self.p_cov), 0.0))
        return std

    @property
    def params_covariance(self) -> Array:
        """Covariance (P, P) of the parameters now."""
        out = np.zeros((len(self.model.p),) * 2)
        out[np.ix_(self.free, self.free)] = self.p_cov
        return out

    # the filter's steps, with the parameter block --------------------------------------------

    def _kept_state(self) -> tuple:
        return super()._kept_state(), self.cross.copy()

    def _restore_state(self, kept: tuple) -> None:
        base, self.cross = kept
        super()._restore_state(base)

    def _predict_to(self, t: float) -> float:
        dt = super()._predict_to(t)
        if dt > 0:  # C <- F C, per coordinate F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]
            nv, c = self.nv, self.cross
            c[:nv] += dt * c[nv : 2 * nv] + 0.5 * dt * dt * c[2 * nv :]
            c[nv : 2 * nv] += dt * c[2 * nv :]
            over = np.flatnonzero(np.diag(self.cov)[:nv] > self._cap)
            if over.size:  # a coordinate nothing observes stays within its range: scale its rows of P and C together
                scale = np.ones(3 * nv)
                for b in range(3):
                    scale[b * nv + over] = np.sqrt(self._cap[over] / np.diag(self.cov)[over])
                self.cov *= scale[:, None] * scale[None, :]
                self.cross *= scale[:, None]
                self._q_std = np.sqrt(np.diag(self.cov)[:nv])
        return dt

    def _measure(self, t: float, frame: Array) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], Array, int, int, float, float]:
        nv, n_f = self.nv, len(self.free)
        positions, jac = self.model.kinematics(self.q)
        residual = frame - positions  # (M, 3) [m]
        if np.isinf(frame).any():
            raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
        visible = ~np.isnan(frame).any(axis=1)
        u = np.concatenate([jac, self.model.param_jacobian(positions)[:, :, self.free]], axis=2)  # (M, 3, nv + P_f)
        # the measured block [q | p] of the joint covariance, and its columns for the whole state
        p_zm = np.block([[self.cov[:, :nv], self.cross], [self.cross[:nv].T, self.p_cov]])  # (3 nv + P_f, n)
        p_m = p_zm[self._measured]  # (n, n)
        gated = np.zeros(self.model.n_markers, dtype=bool)
        rows = np.flatnonzero(visible)
        if rows.size:
            s_m = u[rows] @ p_m @ u[rows].transpose(0, 2, 1) + self.variance[rows, None, None] * np.eye(3)  # (k, 3, 3)
            d2 = np.einsum("ki,ki->k", residual[rows], np.linalg.solve(s_m, residual[rows][:, :, None])[:, :, 0])
            gated[rows] = d2 > self.gate
        used = visible & ~gated
        rows = np.flatnonzero(used)
        n_c = len(self._coupling)
        if rows.size == 0:
            return used, gated, np.sqrt(np.maximum(np.diag(self.cov)[:nv], 0.0)), 0, int(gated.sum()), 0.0, 0.0
        h = u[rows].reshape(-1, nv + n_f)  # (3k, n)
        r = residual[rows].reshape(-1)
        variance = np.repeat(self.variance[rows], 3)
        if n_c:
            h = np.vstack([h, np.hstack([self._coupling, np.zeros((n_c, n_f))])])
            r = np.concatenate([r, -(self._coupling @ self.model.difference(self._zero, self.q))])
            variance = np.concatenate([variance, self._coupling_variance])
        g = h @ p_zm.T  # cov(y, state) (3k + n_c, 3 nv + P_f)
        s = g[:, self._measured] @ h.T + np.diag(variance)
        chol = np.linalg.cholesky(s)
        white = np.linalg.solve(chol, np.column_stack([g, r]))  # L^-1 [G | r] (a small dense solve beats a triangular call's overhead here)
        white_g, white_r = white[:, :-1], white[:, -1]
        dz = white_g.T @ white_r  # K r = G' S^-1 r
        x = 3 * nv
        wx, wp = white_g[:, :x], white_g[:, x:]
        self.cov -= wx.T @ wx
        self.cov = 0.5 * (self.cov + self.cov.T)
        self.cross -= wx.T @ wp
        if self.refine:
            self.p_cov -= wp.T @ wp
            self.p_cov = 0.5 * (self.p_cov + self.p_cov.T)
        self.va += dz[nv:x]
        self._dq[:] = dz[:nv]
        self._dp = dz[x:]
        nis, logdet = float(white_r @ white_r), 2.0 * float(np.sum(np.log(np.diag(chol))))
        return used, gated, np.sqrt(np.maximum(np.diag(self.cov)[:nv], 0.0)), int(rows.size), int(gated.sum()), nis, logdet

    def _apply(self, dq: Array) -> None:
        super()._apply(dq)
        if self.refine:
            p = self.model.p.copy()
            p[self.free] = np.clip(p[self.free] + self._dp, self._lower, self._upper)
            self.model.set_params(p)

    def _restart(self, t: float, frame: Array) -> Estimate:
        """Restart by IK as JerkEKF does; the pose's dependence on p enters its covariance and C.

        The IK pose moves with p as dq = -G dp, G = (J'WJ + I)^-1 J'W dh/dp: P_qq += G Σ G', C_q = -G Σ.
        """
        estimate = super()._restart(t, frame)
        if estimate.reacquired:
            nv = self.nv
            positions, jac = self.model.kinematics(self.q)
            seen = ~np.isnan(frame).any(axis=1)
            w = np.repeat(1.0 / self.variance[seen], 3)
            j = jac[seen].reshape(-1, nv)
            jp = self.model.param_jacobian(positions)[seen][:, :, self.free].reshape(-1, len(self.free))
            gain = np.linalg.solve(j.T @ (w[:, None] * j) + np.eye(nv), j.T @ (w[:, None] * jp))  # (nv, P_f)
            self.cross[:] = 0.0
            self.cross[:nv] = -gain @ self.p_cov
            self.cov[:nv, :nv] += gain @ self.p_cov @ gain.T
            self._q_std = np.sqrt(np.diag(self.cov)[:nv])
            estimate = estimate._replace(q_std=self._q_std.copy(), q_cov=self.cov[:nv, :nv].copy())
        return estimate
