"""Stage 2: an Extended Kalman Filter with a white-noise-jerk process model, for any MarkerModel.

State: mean configuration q (nq,) on Pinocchio's manifold, velocity qd (nv,) and acceleration
qdd (nv,) in its tangent space. The covariance P (3 nv, 3 nv) is over the error state
[δq | δqd | δqdd], block by block (δq in the tangent space at q; units rad or m, per second, per
second squared). The mean moves with `pin.integrate`, so a floating base works; joint limits are
enforced on the mean.

Prediction is exact for the linear jerk model at any step (it composes: two 1 ms steps equal one
2 ms step), so a frame is predicted to its own timestamp and `predict(t)` gives estimates in
between. Each visible marker is gated on its Mahalanobis distance (chi-square, 3 dof); the
update works in information form on the q block (kernels.gated_update).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from ..body.ik import solve_ik
from ..body.model import MarkerModel
from ..errors import TrackingError
from ..kernels import advance_euclidean, enforce_limits, gated_update, jerk_transition, persistent_gating, predict_state

Array = npt.NDArray[np.float64]
DEFAULT_GATE_PROBABILITY = 0.999
DEFAULT_LOST_FRAMES = 10
DEFAULT_REACQUIRE_AFTER_S = 0.1
DEFAULT_MARKER_LOST_S = 0.25  # longer than a label swap lasts
LOG_2PI = float(np.log(2.0 * np.pi))
INITIAL_MOTION_S = 0.1  # v and a start with the spread the jerk noise builds in this time


class Estimate(NamedTuple):
    """The filter's output at one time (a NamedTuple: cheap to make at every step).

    Attributes:
        time: Time in [s].
        q: Configuration (nq,).
        qd: Tangent velocity (nv,).
        qdd: Tangent acceleration (nv,).
        q_std: Standard deviation of q per tangent coordinate (nv,) [rad] or [m].
        q_cov: Covariance of q in the tangent space at q (nv, nv) [rad², m², rad·m]: the filter's
            q block at this time, in an array the filter never writes again (the caller may keep
            it); diag(q_std²) before the first frame.
        nis: Normalised innovation squared of the used markers (0 without an update).
        dof: Degrees of freedom of `nis` (3 per used marker).
        used: Markers that updated the state (M,).
        gated: Visible markers rejected by the gate (M,).
        reacquired: True when this frame restarted the track by IK.
    """

    time: float
    q: Array
    qd: Array
    qdd: Array
    q_std: Array
    q_cov: Array
    nis: float
    dof: int
    used: npt.NDArray[np.bool_]
    gated: npt.NDArray[np.bool_]
    reacquired: bool = False


@dataclass
class History:
    """What the RTS smoother needs, one entry per update step (lists of arrays).

    Each entry k: time, dt from the previous entry [s], the filtered mean (q, [v | a]) and
    covariance after the update, the update's own step of the state (3 nv,) [dq | dv | da] (what the
    markers moved it by, before the joint limits held it: zeros without an update or at a restart),
    and whether the track restarted. `jerk_psd` (nv,) is the motion model the filter ran with (the
    smoother predicts with the same).
    """

    jerk_psd: Array

    time: list = field(default_factory=list)
    dt: list = field(default_factory=list)
    q_filt: list = field(default_factory=list)
    va_filt: list = field(default_factory=list)
    cov_filt: list = field(default_factory=list)
    update: list = field(default_factory=list)
    restart: list = field(default_factory=list)


def joint_limits(model: MarkerModel) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], Array, Array]:
    """(q index, tangent index, lower, upper) of every tracked one-coordinate joint with finite limits (fresh arrays)."""
    table = model.joint_table
    rows = (table.nq == 1) & (np.isfinite(table.lower) | np.isfinite(table.upper))
    return table.q_index[rows], table.v_index[rows], table.lower[rows], table.upper[rows]


def max_variances(model: MarkerModel) -> Array:
    """Largest variance (nv,) the filter lets each q coordinate reach: (range / 2)² for a bounded joint,
    π² for a continuous joint (`JointTable.max_variance`) and a floating base's rotation, inf for an
    unbounded translation."""
    cap = np.full(model.nv, np.inf)
    if model.floating:
        cap[3:6] = np.pi**2
    table = model.joint_table
    cap[table.v_index] = table.max_variance
    return cap


def coupling_rows(model: MarkerModel) -> tuple[Array, Array]:
    """The config's soft couplings q[joint] ≈ ratio · q[follows] as rows (n_c, nv) and variances (n_c,) [rad²]."""
    rows = np.zeros((len(model.config.couplings), model.nv))
    for k, c in enumerate(model.config.couplings):
        rows[k, model.joint_tangent_index(c.joint)] = 1.0
        rows[k, model.joint_tangent_index(c.follows)] -= c.ratio
    return rows, np.array([c.std**2 for c in model.config.couplings])


class JerkEKF:
    """Jerk-model EKF tracking `model`'s configuration from marker frames.

    Works the moment it is built: noise from the model's config (marker_std, jerk_psd), the first
    frame initialises it by IK. Use `step(t, frame)` per marker frame and `predict(t)` in between.

    Args:
        model: The marker model (calibrated or not).
        gate_probability: Per-marker chi-square (3 dof) gate; a marker beyond it is rejected.
        lost_frames: Consecutive frames with most visible markers gated that declare the track lost.
        reacquire_after_s: A gap without any update longer than this restarts the track by IK.
        marker_lost_s: One marker gated without a break for longer than this [s] also restarts it
            (a joint that drifted while its marker was hidden).
        record: Keep a `History` for the RTS smoother.
        jerk_psd: The motion model's spectral density per tangent coordinate (nv,) [rad²/s⁵ or
            m²/s⁵]; default the model's `noise.jerk_psd`.
        marker_std: Marker noise std (M,) [m]; default the model's `noise.marker_std`.
    """

    def __init__(
        self,
        model: MarkerModel,
        gate_probability: float = DEFAULT_GATE_PROBABILITY,
        lost_frames: int = DEFAULT_LOST_FRAMES,
        reacquire_after_s: float = DEFAULT_REACQUIRE_AFTER_S,
        marker_lost_s: float = DEFAULT_MARKER_LOST_S,
        record: bool = False,
        jerk_psd: npt.ArrayLike | None = None,
        marker_std: npt.ArrayLike | None = None,
    ) -> None:
        self.model = model
        self.nv = model.nv
        self.gate = float(chi2.ppf(gate_probability, 3))
        self.lost_frames = lost_frames
        self.reacquire_after_s = reacquire_after_s
        self.marker_lost_s = marker_lost_s
        std = model.marker_std if marker_std is None else np.broadcast_to(np.asarray(marker_std, dtype=float), (model.n_markers,))
        psd = model.jerk_psd if jerk_psd is None else np.broadcast_to(np.asarray(jerk_psd, dtype=float), (model.nv,))
        if not (np.all(np.isfinite(std)) and np.all(std > 0)):
            raise TrackingError(f"marker_std: {np.asarray(std).tolist()} must be positive stds in m, one per marker")
        if not (np.all(np.isfinite(psd)) and np.all(psd >= 0)):
            raise TrackingError(f"jerk_psd: {np.asarray(psd).tolist()} must be non-negative spectral densities, one per tangent coordinate")
        self.marker_std = np.ascontiguousarray(std, dtype=float)
        self.variance = self.marker_std**2
        self.psd = np.ascontiguousarray(psd, dtype=float)
        self.history = History(jerk_psd=self.psd.copy()) if record else None
        self.time: float | None = None
        self.q = model.neutral()
        self.va = np.zeros(2 * self.nv)  # [qd | qdd]
        self.cov = np.zeros((3 * self.nv, 3 * self.nv))
        self._dq = np.zeros(self.nv)
        self._q_std = np.full(self.nv, np.inf)
        self._frame_shape = (model.n_markers, 3)
        self._limits = joint_limits(model)
        self._euclidean = model.nq == model.nv
        self._max_variance = max_variances(model)
        self._gated_since = np.full(model.n_markers, np.inf)
        self._last_update: float | None = None
        self._bad_frames = 0
        self.log_likelihood = 0.0  # of the used markers' innovations, summed over updates
        self._coupling, self._coupling_variance = coupling_rows(model)
        self._no_coupling = np.zeros(0)
        self._zero = model.neutral()

    @property
    def initialized(self) -> bool:
        """True once a frame with visible markers has started the track."""
        return self.time is not None

    # public API ------------------------------------------------------------------------------

    def step(self, t: float, frame: npt.ArrayLike) -> Estimate:
        """Predict to time t [s], then update with the marker frame (M, 3) [m], NaN = missing."""
        frame = np.asarray(frame, dtype=float)
        if frame.shape != self._frame_shape:
            raise TrackingError(f"frame at t={t} s has shape {frame.shape}, expected {self._frame_shape}")
        if not self.initialized or self._lost(t):
            if np.isinf(frame).any():
                raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
            return self._restart(t, frame)
        record = self.history is not None
        dt = self._predict_to(t)
        va_predicted = self.va.copy() if record else self.va
        used, gated, q_std, n_used, n_gated, nis, logdet = self._measure(t, frame)
        self._q_std = q_std
        update = np.zeros(3 * self.nv) if record else None
        if n_used:
            dof = 3 * n_used + len(self._coupling)
            self.log_likelihood -= 0.5 * (nis + logdet + dof * LOG_2PI)
            if update is not None:
                update[: self.nv], update[self.nv :] = self._dq, self.va - va_predicted
            self._apply(self._dq)
            self._last_update = t
        self._bad_frames = self._bad_frames + 1 if n_gated > n_used and n_gated + n_used >= 2 else 0
        if (n_gated or n_used) and persistent_gating(self._gated_since, used, gated, t) > self.marker_lost_s:
            self._bad_frames = self.lost_frames  # restart at the next frame (0 when nothing is gated)
        if update is not None:
            self._record(t, dt, restart=False, update=update)
        return self._estimate(t, q_std, used, gated, nis, n_used, len(self._coupling) if n_used else 0)

    def warm_up(self) -> None:
        """Load the compiled kernels (tens of ms the first time) on a private twin, so the first real step costs what the others do.

        The filter itself is left as it was (not started by it).
        """
        twin = copy.deepcopy(self)
        twin.history = None
        zero = self.model.positions(self.model.neutral())
        twin.step(0.0, zero)
        twin.step(1e-3, zero)
        twin.predict(2e-3)

    def predict(self, t: float) -> Estimate:
        """The estimate at time t [s] without a measurement (output between frames, a control loop's now).

        The filter stays at its last update: a frame exposed before t but arriving after it (as
        frames do) is still taken by `step`, as long as it is newer than the last update.
        """
        if not self.initialized:
            raise TrackingError("predict() before the first frame: call step(t, frame) first")
        kept = self._kept_state()
        try:
            self._predict_to(t)
            none = np.zeros(self.model.n_markers, dtype=np.bool_)
            # q_cov without a copy: the restore below rebinds self.cov, so nothing else holds this array
            return self._estimate(t, self._q_std.copy(), none, none, q_cov=self.cov[: self.nv, : self.nv])
        finally:
            self._restore_state(kept)

    def lose_track(self) -> None:
        """Make the next `step` restart the track by IK (e.g. its labels were found wrong)."""
        self._bad_frames = self.lost_frames

    def restarts_at(self, t: float) -> bool:
        """True when `step(t, ...)` would (re)start the track by IK: before the first frame, or the track lost by t [s]."""
        return not self.initialized or self._lost(t)

    def predicted_markers(self, t: float) -> tuple[Array, Array, Array]:
        """The markers as predicted for time t [s], the filter left at its last update (for labelling points).

        Returns:
            (positions (M, 3) [m], their Jacobian d position / d q (M, 3, nv), the covariance of
            the state (3 nv, 3 nv) at t); positions and Jacobian are the model's buffers, valid
            until its next kinematics call.
        """
        if not self.initialized:
            raise TrackingError("predicted_markers() before the first frame: call step(t, frame) first")
        kept = self._kept_state()
        try:
            self._predict_to(t)
            positions, jac = self.model.kinematics(self.q)
            return positions, jac, self.cov
        finally:
            self._restore_state(kept)

    # internals -------------------------------------------------------------------------------

    def _measure(self, t: float, frame: Array) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], Array, int, int, float, float]:
        """The gated update at the predicted state: covariance and [qd, qdd] in place, the q step in
        `_dq`. Returns used (M,), gated (M,), q_std (nv,), the counts of used and gated markers,
        the NIS and log det S of the used markers' innovation."""
        positions, jac = self.model.kinematics(self.q)
        self._predicted = positions, jac  # the model's buffers, valid until its next kinematics call
        m = self.model.n_markers
        used, gated, q_std = np.empty(m, np.bool_), np.empty(m, np.bool_), np.empty(self.nv)
        coupling_residual = -(self._coupling @ self.model.difference(self._zero, self.q)) if len(self._coupling) else self._no_coupling
        nis, n_used, n_gated, logdet = gated_update(
            self.cov, self.va, jac, frame, positions, self.variance, self.gate,
            self._coupling, coupling_residual, self._coupling_variance, self._dq, used, gated, q_std,
        )
        if n_used < 0:
            raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
        return used, gated, q_std, n_used, n_gated, nis, logdet

    def _apply(self, dq: Array) -> None:
        """Move the mean by the update's q step dq (nv,) (limits respected)."""
        self.q = self._advance(self.q, dq)

    def _predict_to(self, t: float) -> float:
        """Move mean and covariance to time t [s]; returns the step dt [s]."""
        dt = t - self.time  # type: ignore[operator]
        if dt < 0:
            raise TrackingError(f"time goes backwards: {t} s after {self.time} s; give frames in time order")
        if dt > 0:
            self._q_std = np.empty(self.nv)  # a fresh array: earlier estimates keep theirs
            dq = predict_state(self.va, self.cov, dt, self.psd, self._max_variance, self._q_std)
            self.q = self._advance(self.q, dq)
            self.time = t
        return dt

    def _kept_state(self) -> tuple:
        """What a prediction changes, to be put back (`predict` leaves the filter at its last update)."""
        return self.q, self.va.copy(), self.cov.copy(), self.time, self._q_std

    def _restore_state(self, kept: tuple) -> None:
        self.q, self.va, self.cov, self.time, self._q_std = kept

    def _advance(self, q: Array, dq: Array) -> Array:
        """q ⊕ dq (a new array) inside the joint limits, at a limit no motion outwards."""
        if self._euclidean:  # nq == nv: q + dq, limits included, in one compiled call
            return advance_euclidean(q, dq, self.va, *self._limits)
        q = self.model.integrate(q, dq)
        enforce_limits(q, self.va, *self._limits)
        return q

    def _lost(self, t: float) -> bool:
        gap = self._last_update is None or t - self._last_update > self.reacquire_after_s
        return gap or self._bad_frames >= self.lost_frames

    def _restart(self, t: float, frame: Array) -> Estimate:
        """(Re)start the track at the IK pose of this frame; velocities zero, wide covariance."""
        if self.time is not None and t < self.time:
            raise TrackingError(f"time goes backwards: {t} s after {self.time} s; give frames in time order")
        visible: npt.NDArray[np.bool_] = ~np.any(np.isnan(frame), axis=1)
        if not visible.any():
            if self.initialized:
                return self.predict(t)
            return self._estimate(t, self._q_std.copy(), visible, visible, q_cov=np.diag(self._q_std**2))
        seeds = [None] if not self.initialized else [self.q, None]
        fits = [solve_ik(self.model, frame, q0=seed) for seed in seeds]
        fit = min(fits, key=lambda f: f.rms_m)
        self.q = fit.q
        self.va[:] = 0.0
        self.cov = self._initial_covariance(fit.q, visible)
        self.time = t
        self._last_update = t
        self._bad_frames = 0
        self._gated_since[:] = np.inf
        self._q_std = np.sqrt(np.diag(self.cov)[: self.nv])
        if self.history is not None:
            dt = 0.0 if not self.history.time else t - self.history.time[-1]
            self._record(t, dt, restart=True, update=np.zeros(3 * self.nv))
        return self._estimate(t, self._q_std.copy(), visible, np.zeros_like(visible), reacquired=True)

    def _initial_covariance(self, q: Array, visible: npt.NDArray[np.bool_]) -> Array:
        """q block from the IK's information (plus a 1-unit prior); qd, qdd from the jerk noise over 0.1 s."""
        nv = self.nv
        _, jac = self.model.kinematics(q)
        j = jac[visible].reshape(-1, nv) / np.repeat(self.marker_std[visible], 3)[:, None]
        cov = np.zeros((3 * nv, 3 * nv))
        information_inverse = np.linalg.inv(j.T @ j + np.eye(nv))
        cov[:nv, :nv] = 0.5 * (information_inverse + information_inverse.T)
        _, qn = jerk_transition(INITIAL_MOTION_S)
        cov[nv : 2 * nv, nv : 2 * nv] = np.diag(self.psd * qn[1, 1])
        cov[2 * nv :, 2 * nv :] = np.diag(self.psd * qn[2, 2])
        return cov

    def _estimate(
        self, t: float, q_std: Array, used, gated, nis: float = 0.0, n_used: int = 0, n_coupled: int = 0, reacquired: bool = False,
        q_cov: Array | None = None,
    ) -> Estimate:
        nv = self.nv
        q_cov = self.cov[:nv, :nv].copy() if q_cov is None else q_cov  # (nv, nv), the state's q block now
        return Estimate(
            t, self.q, self.va[:nv].copy(), self.va[nv:].copy(), q_std, q_cov, nis, 3 * n_used + n_coupled, used, gated, reacquired
        )

    def _record(self, t: float, dt: float, restart: bool, update: Array) -> None:
        h = self.history
        assert h is not None  # recorded only with a history
        h.time.append(t)
        h.dt.append(dt)
        h.q_filt.append(self.q.copy())
        h.va_filt.append(self.va.copy())
        h.cov_filt.append(self.cov.copy())
        h.update.append(update)
        h.restart.append(restart)
