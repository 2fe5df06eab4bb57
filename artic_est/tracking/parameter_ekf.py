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

Cost: compiled (`kernels.consider`): the markers' Jacobian columns that can be non-zero
(`MeasuredLayout`), the gated update in innovation form, C <- F C on the q rows. The 480 Hz cycle
(`benchmarks/bench_ekf.py --consider-only`): consider 1.6× the plain filter's on the index finger
(4 + 29), 1.7× on the hand plugin (26 + 64); refine 2.5×, most of the rest `MarkerModel.set_params`
at every frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..body.model import MarkerModel
from ..errors import TrackingError
from ..kernels import consider_update, measured_jacobian, predict_cross
from ..kernels.consider import BASE_ROTATION, BASE_XYZ, OFFSET, Q_COLUMN, SEGMENT
from .ekf import Estimate, JerkEKF

Array = npt.NDArray[np.float64]


def parameter_covariance(model: MarkerModel) -> Array:
    """The covariance (P, P) of the model's parameters: its calibration posterior, else its prior (diag std²)."""
    cov = model.param_covariance
    return np.diag(model.params.std**2) if cov is None else cov


class MeasuredLayout(NamedTuple):
    """Where each marker's d h / d [q | p_free] is non-zero, as the kernels read it (`kernels.consider`).

    Attributes:
        cols: Measured index (M, K) of column k of marker i: a q coordinate j < nv, free parameter
            f at nv + f (unused columns 0).
        kind, which: How `measured_jacobian` computes that column, and of what (M, K).
        n_columns: Columns per marker (M,).
        segment_parent, segment_axis: Each segment's parent joint (S,) and axis in it (S, 3).
        marker_joint, link_rot: Each marker's joint (M,) and its link's rotation in it (M, 3, 3).
    """

    cols: npt.NDArray[np.int64]
    kind: npt.NDArray[np.int64]
    which: npt.NDArray[np.int64]
    n_columns: npt.NDArray[np.int64]
    segment_parent: npt.NDArray[np.int64]
    segment_axis: Array
    marker_joint: npt.NDArray[np.int64]
    link_rot: Array

    @classmethod
    def of(cls, model: MarkerModel, free: npt.NDArray[np.int64]) -> MeasuredLayout:
        """The structure of `model`'s marker Jacobian (`model.layout`) for the free parameters."""
        column = np.full(len(model.p), -1)
        column[free] = np.arange(len(free))
        prm, layout = model.params, model.layout
        entries: list[list[tuple[int, int, int]]] = []  # per marker: (column, kind, which)
        for i in range(model.n_markers):
            params = [] if model.floating else [(c, BASE_XYZ, c) for c in range(3)] + [(3 + c, BASE_ROTATION, c) for c in range(3)]
            params += [(prm.segments.start + int(k), SEGMENT, int(k)) for k in np.flatnonzero(layout.segment_moves[:, i])]
            params += [(prm.offsets.start + 3 * i + c, OFFSET, c) for c in range(3)]
            entries.append([(int(j), Q_COLUMN, int(j)) for j in np.flatnonzero(layout.support[i])])
            entries[-1] += [(model.nv + int(column[p]), kind, which) for p, kind, which in params if column[p] >= 0]
        table = np.zeros((3, model.n_markers, max(map(len, entries))), dtype=np.int64)  # cols, kind, which
        for i, e in enumerate(entries):
            table[:, i, : len(e)] = np.array(e, dtype=np.int64).reshape(-1, 3).T
        return cls(
            table[0],
            table[1],
            table[2],
            np.array([len(e) for e in entries], dtype=np.int64),
            layout.segment_parent,
            layout.segment_axis_in_parent,
            layout.marker_joint,
            layout.link_rot,
        )


def base_jexp(model: MarkerModel) -> Array:
    """Jexp3 (3, 3) of a fixed base's rotation vector (zeros for a floating base, whose pose is in q)."""
    return np.zeros((3, 3)) if model.floating else pin.Jexp3(model.p[3:6])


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
        self._cap = self._max_variance  # applied by predict_cross, to C's rows as well (predict_state would scale P_xx alone)
        self._max_variance = np.full(self.nv, np.inf)
        self._layout = MeasuredLayout.of(self.model, self.free)
        self._u = np.zeros((self.model.n_markers, 3, self._layout.cols.shape[1]))  # the markers' Jacobian columns
        self._base_jexp = base_jexp(self.model)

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
        if dt > 0:  # C <- F C; the joint-range cap on P_xx and C's rows together
            predict_cross(self.cov, self.cross, dt, self._cap, self._q_std)
        return dt

    def _measure(self, t: float, frame: Array) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], Array, int, int, float, float]:
        model = self.model
        positions, jac = model.kinematics(self.q)
        lay = self._layout
        measured_jacobian(
            jac, positions, model._placements, model._rot_base, model._trans_base, self._base_jexp, lay.segment_parent,
            lay.segment_axis, lay.marker_joint, lay.link_rot, lay.kind, lay.which, lay.n_columns, self._u,
        )
        m = model.n_markers
        used, gated, q_std = np.empty(m, np.bool_), np.empty(m, np.bool_), np.empty(self.nv)
        coupling_residual = -(self._coupling @ model.difference(self._zero, self.q)) if len(self._coupling) else self._no_coupling
        nis, n_used, n_gated, logdet = consider_update(
            self.cov, self.cross, self.p_cov, self.va, self._u, lay.cols, lay.n_columns, frame, positions,
            self.variance, self.gate, self._coupling, coupling_residual, self._coupling_variance, self.refine, self._dq, self._dp,
            used, gated, q_std,
        )
        if n_used == -1:
            raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
        if n_used == -2:
            raise TrackingError(
                f"covariance: the innovation covariance at t={t} s is not positive definite; give a positive semi-definite covariance"
            )
        return used, gated, q_std, n_used, n_gated, nis, logdet

    def _apply(self, dq: Array) -> None:
        super()._apply(dq)
        if self.refine:
            p = self.model.p.copy()
            p[self.free] = np.clip(p[self.free] + self._dp, self._lower, self._upper)
            self.model.set_params(p)
            self._base_jexp = base_jexp(self.model)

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
            jp = self.model.param_jacobian(positions)[seen][:, :, self.free].reshape(len(w), len(self.free))  # (3 k, P_f)
            gain = np.linalg.solve(j.T @ (w[:, None] * j) + np.eye(nv), j.T @ (w[:, None] * jp))  # (nv, P_f)
            self.cross[:] = 0.0
            self.cross[:nv] = -gain @ self.p_cov
            self.cov[:nv, :nv] += gain @ self.p_cov @ gain.T
            self._q_std = np.sqrt(np.diag(self.cov)[:nv])
            estimate = estimate._replace(q_std=self._q_std.copy(), q_cov=self.cov[:nv, :nv].copy())
        return estimate
