"""Stage 1, calibration: the subject's base pose, segment lengths and marker offsets, jointly with every frame's pose.

Unknowns: the free parameters p (prior std > 0; std 0 holds a parameter) and one pose per frame,
a tangent increment v_i (nv,) around a seed (q_i = seed_i ⊕ v_i, `pin.integrate`). The cost is
the MAP one,

    1/2 Σ_i Σ_seen m  ρ(|h_m(p, q_i) - y_im|² / σ_m²)  +  1/2 Σ_i Σ_c ((q_i[j_c] - a_c q_i[f_c]) / s_c)²
        +  1/2 Σ_k ((p_k - p0_k) / std_k)²,

with ρ(s) = s (least squares) or a robust ρ on each marker's 3-vector residual (Huber, soft-L1,
or the redescending Cauchy ρ(s) = log(1 + s)); the middle term is the config's soft couplings
(`couplings: [{joint, follows, ratio, std}]`, the same rows the filter applies), a prior on every
frame's pose; bounds are the segments' `min`/`max`; poses stay inside the joint limits (a bounded
joint is evaluated clipped to its limits). Frames with missing markers count for the markers they
see. The per-frame pose fits (IK seeds, refinements, refits: `poses.py`) minimise the same pose
terms.

Solver: `scipy.optimize.least_squares` ('trf', its sparse LSMR trust-region solver) with the
analytic Jacobian as a sparse CSR matrix: a frame's rows touch only its own pose and p, so an
iteration costs linear time in N; the index arrays are built once per pass, evaluations only fill
values. Two things make it converge in a few dozen evaluations whatever N:

- whitened variables (`_Preconditioned`): each pose follows the parameters the way its own best
  fit does and is scaled by its own curvature, the unbounded parameters are whitened by the
  posterior, so the normal matrix is the identity but for the few bounded parameters;
- short passes: each starts by refining every pose alone with p held (batched
  Levenberg-Marquardt: the poses carry most of the nonlinearity) and rebuilds the variables
  there. Once during the solve and once at its end, every frame is also refitted from random
  starts: a noisy frame can fit nearly as well in a wrong local pose, and such frames bias p.

Robust loss (`huber`, `soft_l1`, `cauchy`) by iteratively reweighted least squares: scipy's `loss=` would
also bend the prior residuals, so instead each marker observation k gets the weight
w_k = ρ'(s_k) (s_k = |r_k|² / c², r_k its 3-vector residual [m], c = `robust_scale_m`),
recomputed after every pass until the weights settle. At that fixed point the gradient is the
robust cost's; the priors are never reweighted.

Posterior covariance: (J'J)^-1 at the optimum (priors, couplings and robust weights included)
restricted to p, by the Schur complement over the poses (free poses: an active joint limit adds
nothing). The identifiability report uses the same information.

Diagnostics: the residuals' noise level against the configured one (`noise_ratio`); per joint, its
per-frame std given p (markers and couplings, at the residuals' noise level, median over the
frames): joints it leaves undetermined (std at least that of a uniform spread over the limits) get
one line, the others a warning when their motion beyond that noise is small.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import scipy.linalg
import scipy.sparse
from scipy.optimize import least_squares
from scipy.stats import chi2

from .config import vec3
from .errors import CalibrationError
from .identifiability import Direction, identifiable_covariance, prior_decided_directions, told_part
from .ik import align_base, solve_ik
from .model import MarkerModel
from .poses import (
    DEFAULT_FRAMES,
    SEED_ITERATIONS,
    Couplings,
    Progress,
    farthest_point_sampling,
    fit_poses,
    integrate_poses,
    limited_joints,
    marker_positions,
    min_visible_markers,
    pose_features,
    seed_poses,
    select_frames,
)

Array = npt.NDArray[np.float64]

DEFAULT_MIN_RANGE_RAD = np.radians(10.0)
ROBUST_LOSSES = ("huber", "soft_l1", "cauchy")
_PASS_EVALUATIONS = 10  # joint steps per pass before the poses are refined and the variables rebuilt
_SETTLED_EVALUATIONS = 2  # a pass meeting the tolerances within this many evaluations ends the solve
_REFINE_ITERATIONS = 10  # Levenberg-Marquardt iterations refining the poses at the start of a pass
_COST_TOLERANCE = 1e-3  # cost change [1/2 chi-square] below which a pass has converged (p within ~0.05 std)
_XTOL, _GTOL = 1e-8, 1e-8  # scipy's defaults
_REFIT_PASS = 1  # the pass (0-based) before which every frame is refitted from random starts
_REFIT_STARTS = 4  # random starts per frame
_REFIT_GAIN = 0.5  # cost decrease [1/2 chi-square] that makes a frame take a refitted pose
_REFIT_ITERATIONS = 12  # Levenberg-Marquardt iterations of each random start
_WARM_START_FRAMES = 100  # above this many frames, a spread-out subset of this size is solved first
_WEIGHT_TOLERANCE = 1e-3  # robust weights have settled when none moves more than this
_ON_LIMIT = 1e-9  # a pose coordinate this close to a joint limit is on it
NOISE_FLOOR = 0.5  # the calibrated model's marker noise is at least this share of the configured one
_NOISE_RATIO_WARNING = 1.5  # residuals this many times larger or smaller than the configured noise get a warning


@dataclass(frozen=True)
class CalibrationResult:
    """What `calibrate` found. P parameters (`model.params.names` order), N frames, M markers.

    Attributes:
        model: The calibrated model: its parameters' values are the estimates and their prior
            stds the posterior stds (what `write_calibrated_yaml` writes).
        params: Estimated parameters (P,) [m] or [rad] (base rotation: rotation vector of the
            deviation from the input model's prior rotation).
        std: Posterior std (P,) (0 for held parameters).
        initial: The starting parameters (P,) (the input model's `p`).
        prior: The prior means (P,) (the input model's `params.values`).
        covariance: Posterior covariance of the parameters (P, P).
        information: The Fisher information of the markers and couplings on the parameters
            (P, P), poses eliminated (the priors on p excluded).
        at_bound: (P,) True where the estimate sits on a bound (its std ignores the bound).
        prior_decided: (P,) True where a parameter moves much along an `unidentified` direction.
        frames: Indices (N,) of the recording's frames used.
        q: Configurations (N, nq) of those frames.
        rms_m: RMS marker residual (M,) [m] over the frames where the marker is seen (NaN if never).
        cost: Final cost (robust marker cost + priors, 1/2 Σ r² convention) [-].
        solver_s: Wall time of the whole calibration [s].
        unidentified: The directions the data leaves to the priors, one line each.
        directions: The same as `identifiability.Direction` values.
        warnings: One line each: residuals off the configured noise, the joints the markers do
            not determine frame by frame (one line), a joint that barely moves, an unseen
            marker, a bound hit.
        joint_motion: Range of motion (n_joints,) of each tracked joint over the frames, noise
            removed (`_joint_motion`) [rad] or [m]: noisy poses alone do not make a joint look as
            if it moved.
        undetermined: Tracked joints whose value one frame's markers (and couplings) do not
            determine (`_undetermined_joints`).
        noise_ratio: sqrt(chi-square / degrees of freedom) of the whitened residuals at the
            optimum: about 1 when `noise.marker_std` is the data's noise.
        weights: Final robust weights (N, M) (1 for least squares, 0 where not seen).
        robust: The robust loss used, or None.
        iterations: Jacobian evaluations of the solver.
        filter_covariance: The posterior covariance (P, P) without the directions left to the
            priors (`identifiability.identifiable_covariance`): what the calibrated YAML carries
            into the filter.
        marker_std_m: Each marker's noise std (M,) [m] as its residuals measure it (robust: the
            median squared residual, corrected for what the pose fit absorbs; NaN if never seen).
        recording_frames: Frames of the whole recording whose filter likelihood the parameters
            maximise (`frames="all"` with times: `recording_calibration`), 0 when only `frames`
            were used.
    """

    model: MarkerModel
    params: Array
    std: Array
    initial: Array
    prior: Array
    covariance: Array
    information: Array
    at_bound: npt.NDArray[np.bool_]
    prior_decided: npt.NDArray[np.bool_]
    frames: npt.NDArray[np.int64]
    q: Array
    rms_m: Array
    cost: float
    solver_s: float
    unidentified: list[str]
    directions: tuple[Direction, ...]
    warnings: list[str]
    joint_motion: Array
    undetermined: tuple[str, ...]
    noise_ratio: float
    weights: Array
    robust: str | None
    iterations: int
    filter_covariance: Array
    marker_std_m: Array
    recording_frames: int = 0

    def summary(self) -> str:
        """A table: parameter, initial, calibrated, ±std, unit (mm for m, deg for rad) and flags."""
        prm = self.model.params
        lines = [f"{'parameter':<24} {'initial':>10} {'calibrated':>11} {'±std':>9}  unit  flags"]
        for k, name in enumerate(prm.names):
            scale, unit = (1000.0, "mm") if prm.units[k] == "m" else (180.0 / np.pi, "deg")
            flags = [
                flag
                for flag, on in (
                    ("held", self.covariance[k, k] == 0), ("prior-decided", self.prior_decided[k]), ("at bound", self.at_bound[k])
                )
                if on
            ]
            lines.append(
                f"{name:<24} {self.initial[k] * scale:10.2f} {self.params[k] * scale:11.2f} "
                f"{self.std[k] * scale:9.2f}  {unit:<4}  {', '.join(flags)}"
            )
        lines.append("")
        refined = f", refined over all {self.recording_frames} frames of the recording" if self.recording_frames else ""
        lines.append(f"{len(self.frames)} frames{refined}, cost {self.cost:.1f}, {self.solver_s:.2f} s")
        lines.append("marker noise [mm]: " + ", ".join(f"{n} {1000 * s:.2f}" for n, s in zip(self.model.marker_names, self.marker_std_m)))
        names = self.model.marker_names
        lines.append("rms residual [mm]: " + ", ".join(f"{n} {1000 * r:.1f}" for n, r in zip(names, self.rms_m)))
        if self.unidentified:
            lines.append("directions the markers cannot tell (the priors decide them):")
            lines += [f"  {d}" for d in self.unidentified]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# input checks -----------------------------------------------------------------------------------


def _check_markers(model: MarkerModel, markers: npt.ArrayLike) -> Array:
    try:
        markers = np.asarray(markers, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError("markers: not an array of numbers; give positions (T, M, 3) in m, NaN = missing") from None
    m = model.n_markers
    if markers.ndim != 3 or markers.shape[1:] != (m, 3):
        raise CalibrationError(
            f"markers: shape {markers.shape} is not (T, M={m}, 3); give one (M, 3) frame per row, "
            f"markers in the model's order {list(model.marker_names)}"
        )
    if markers.shape[0] == 0:
        raise CalibrationError("markers: no frames; give a recording of at least a few frames")
    if np.isinf(markers).any():
        raise CalibrationError("markers: contains inf; write NaN for a missing marker")
    seen = ~np.isnan(markers).any(axis=2)  # (T, M)
    if not seen.any():
        raise CalibrationError("markers: every marker is missing in every frame; check that the labels match the model's markers")
    never = [n for n, s in zip(model.marker_names, seen.any(axis=0)) if not s]
    if never:
        raise CalibrationError(
            f"markers: model marker(s) {never} have no data in any frame, so calibration cannot place them; "
            "record them or remove them from the config"
        )
    return markers


def _frame_indices(model: MarkerModel, markers: Array, frames, progress: Progress | None) -> tuple[npt.NDArray[np.int64], Array]:
    """The frames to use and their IK seeds: chosen (None / a count), every usable one ("all"), or given (indices)."""
    if isinstance(frames, str):
        if frames != "all":
            raise CalibrationError(f"frames: '{frames}' is not a frame count; give a number, 'all', or a list of frame indices")
        usable = np.flatnonzero((~np.isnan(markers).any(axis=2)).sum(axis=1) >= min_visible_markers(model))
        if usable.size == 0:
            raise CalibrationError(
                f"markers: no frame sees {min_visible_markers(model)} or more markers, which a frame needs to tell its pose"
            )
        if progress is not None:
            progress("seeding poses", 0, 1)
        return usable.astype(np.int64), seed_poses(model, markers[usable])
    if frames is None or isinstance(frames, (int, np.integer)):
        n = DEFAULT_FRAMES if frames is None else int(frames)
        if n < 1:
            raise CalibrationError(f"frames: {n} is not a frame count; give 1 or more (default {DEFAULT_FRAMES})")
        return select_frames(model, markers, n, progress)
    indices = np.asarray(frames)
    if indices.ndim != 1 or indices.size == 0 or not np.issubdtype(indices.dtype, np.integer):
        raise CalibrationError("frames: give None, a frame count, or a non-empty list of frame indices")
    bad = indices[(indices < 0) | (indices >= len(markers))]
    if bad.size:
        raise CalibrationError(f"frames: index {int(bad[0])} is outside the recording's {len(markers)} frames (0..{len(markers) - 1})")
    if np.unique(indices).size != indices.size:
        raise CalibrationError("frames: an index is listed twice; list each frame once")
    empty = indices[np.isnan(markers[indices]).any(axis=2).all(axis=1)]
    if empty.size:
        raise CalibrationError(f"frames: frame {int(empty[0])} sees no marker; drop it from the list")
    indices = indices.astype(np.int64)
    return indices, seed_poses(model, markers[indices])


# the least-squares problem ----------------------------------------------------------------------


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


# robust loss ------------------------------------------------------------------------------------


def _robust_weights(loss: str, residuals_m: Array, scale_m: Array) -> Array:
    """ρ'(s) per observation for s = |r|² / c², r (K, 3) [m], c (K,) [m]."""
    s = np.sum(residuals_m**2, axis=1) / scale_m**2
    if loss == "huber":
        return np.where(s <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(s, 1.0)))
    if loss == "cauchy":
        return 1.0 / (1.0 + s)
    return 1.0 / np.sqrt(1.0 + s)


def _robust_cost(loss: str | None, residuals_m: Array, inv_sigma: Array, scale_m: Array) -> float:
    """1/2 Σ c² ρ(s) / σ² (1/2 Σ |r|² / σ² for least squares) over the observations."""
    if loss is None:
        return 0.5 * float(np.sum((residuals_m * inv_sigma[:, None]) ** 2))
    s = np.sum(residuals_m**2, axis=1) / scale_m**2
    if loss == "huber":
        rho = np.where(s <= 1.0, s, 2.0 * np.sqrt(np.maximum(s, 1.0)) - 1.0)
    elif loss == "cauchy":
        rho = np.log1p(s)
    else:
        rho = 2.0 * (np.sqrt(1.0 + s) - 1.0)
    return 0.5 * float(np.sum(rho * (scale_m * inv_sigma) ** 2))


# the solve --------------------------------------------------------------------------------------


def _refit_poses(problem: _Problem, x: Array, rng: np.random.Generator) -> tuple[Array, int]:
    """Refit every frame from `_REFIT_STARTS` random poses inside the limits, the parameters held.

    A frame whose best refit beats its current cost by more than `_REFIT_GAIN` takes it (a
    floating base keeps its pose). Returns the new x and the number of frames changed.
    """
    model = problem.model
    current = problem.poses(x)
    cost = problem.frame_costs(x)
    rows = np.repeat(np.arange(problem.n_frames), _REFIT_STARTS)
    starts = np.array([model.random_configuration(rng) for _ in rows])
    if model.floating:
        starts[:, :7] = current[rows, :7]
    fitted, fitted_cost = problem.fit_poses(x, rows, starts, _REFIT_ITERATIONS)
    fitted_cost = fitted_cost.reshape(problem.n_frames, _REFIT_STARTS)
    best = np.argmin(fitted_cost, axis=1)
    gain = cost - fitted_cost[np.arange(problem.n_frames), best]
    changed = np.flatnonzero(gain > _REFIT_GAIN)
    if changed.size == 0:
        return x, 0
    chosen = fitted.reshape(problem.n_frames, _REFIT_STARTS, model.nq)[changed, best[changed]]
    return problem.reseed(x, changed, chosen), int(changed.size)


def _solve(
    problem: _Problem,
    robust: str | None,
    scale_m: Array,
    progress: Progress | None,
    budget: int,
    x: Array | None = None,
    early_refit: bool = True,
) -> tuple[Array, int, bool]:
    """Minimise the cost from x (default `problem.x0()`), in short passes until one finds nothing left to do.

    Each pass: every pose is refined alone with the parameters held, the whitened variables are
    rebuilt there and trf takes up to `_PASS_EVALUATIONS` joint steps; poses past a limit are then
    moved onto it and, for a robust loss, the weights recomputed. Before pass `_REFIT_PASS` (if
    `early_refit`) and when the solve first settles, every frame is refitted from random starts;
    the solve ends with a pass meeting the tolerances within `_SETTLED_EVALUATIONS`, weights
    settled, no frame refitted.

    Args:
        scale_m: The robust loss's scale per marker (M,) [m].

    Returns:
        x (N nv + n_free,), Jacobian evaluations used, converged.
    """
    rng = np.random.default_rng(0)
    all_frames = np.arange(problem.n_frames)
    tolerance = _COST_TOLERANCE / max(1.0, 0.5 * problem.n_rows)  # relative: about that absolute change
    scale_m = scale_m[problem.marker_of]
    x = problem.x0() if x is None else x
    used, passes, final_refit = 0, 0, False
    while used < budget:
        if passes == _REFIT_PASS and early_refit:
            x, _ = _refit_poses(problem, x, rng)
        refined, _ = problem.fit_poses(x, all_frames, problem.poses(x), _REFINE_ITERATIONS)
        x = problem.reseed(x, all_frames, refined)
        pre = _Preconditioned(problem, x)
        lower, upper = pre.bounds()
        count = [0]

        def jacobian(z: Array, pre: _Preconditioned = pre, count: list[int] = count, used: int = used) -> scipy.sparse.csr_matrix:
            count[0] += 1
            if progress is not None:
                progress("solving", min(used + count[0], budget), budget)
            return pre.jacobian(z)

        solution = least_squares(
            pre.residuals, np.clip(pre.z0(), lower, upper), jac=jacobian, bounds=(lower, upper), method="trf",
            x_scale=pre.x_scale(), tr_solver="lsmr", ftol=tolerance, xtol=_XTOL, gtol=_GTOL,
            max_nfev=min(_PASS_EVALUATIONS, budget - used),
        )
        x = problem.project(pre.x(solution.x))
        used += count[0] + 1  # + the Jacobian the variables were built from
        passes += 1
        settled = True
        if robust:
            new = _robust_weights(robust, problem.marker_residuals(x), scale_m)
            settled = bool(np.max(np.abs(new - problem.weights)) < _WEIGHT_TOLERANCE)
            problem.weights = new
        if settled and solution.status > 0 and count[0] <= _SETTLED_EVALUATIONS:
            if final_refit:
                return x, used, True
            final_refit = True
            x, changed = _refit_poses(problem, x, rng)
            if not changed:
                return x, used, True
    return x, used, False


def calibrate(
    model: MarkerModel,
    markers: npt.ArrayLike,
    frames: int | str | Sequence[int] | None = None,
    robust: str | None = None,
    robust_scale_m: float | None = None,
    progress: Progress | None = None,
    max_iterations: int = 300,
    min_range_rad: float = DEFAULT_MIN_RANGE_RAD,
    times: npt.ArrayLike | None = None,
) -> CalibrationResult:
    """Fit the model's free parameters and every used frame's pose to a marker recording.

    Args:
        model: The initial model: its `p` is the starting point, its `params` the priors
            (mean `values`, `std`, bounds). It is left unchanged.
        markers: Positions of shape (T, M, 3) in [m] in the model's marker order, NaN = missing.
        frames: None for DEFAULT_FRAMES frames chosen to span the motion, a count N, "all" for
            every frame seeing enough markers to tell its pose, or indices.
        robust: None (least squares), 'huber', 'soft_l1' or 'cauchy' (redescending: a far
            outlier loses all weight), on each marker's 3-vector residual.
        robust_scale_m: Residual norm [m] where the robust loss starts down-weighting
            (default 3 × each marker's noise std).
        progress: Optional `progress(stage, done, total)` callback.
        max_iterations: Jacobian evaluations allowed.
        min_range_rad: A revolute joint moving less than this over the frames gets a warning
            (a prismatic one: under 10 % of its limits' span).
        times: Frame times (T,) [s] of the recording. With `frames="all"` they make it a
            whole-recording calibration (`recording_calibration`): the joint solve on
            `RECORDING_START_FRAMES` spread-out frames, then the parameters that maximise the
            tracking filter's likelihood of every frame — consistent where the joint solve keeps
            a bias of order σ².

    Returns:
        The calibrated model, estimates, posterior stds and diagnostics.

    Raises:
        CalibrationError: bad input, in one line (shape, inf, no data, too few observations).
    """
    if isinstance(frames, str) and frames == "all" and times is not None:
        from .recording_calibration import calibrate_recording  # it builds on this function

        return calibrate_recording(model, markers, times, robust, robust_scale_m, progress, max_iterations, min_range_rad)
    start = time.perf_counter()
    if robust is not None and robust not in ROBUST_LOSSES:
        raise CalibrationError(f"robust: '{robust}' is not a robust loss; valid: {list(ROBUST_LOSSES)} or None")
    if robust_scale_m is not None and not robust_scale_m > 0:
        raise CalibrationError(f"robust_scale_m: {robust_scale_m!r} is not a positive length in m; give e.g. 0.01")
    markers = _check_markers(model, markers)
    work, base_warning = _base_prior_from_data(model, markers)  # a private copy: the caller's model never changes
    initial = work.p.copy()  # before the solve sets the estimates on `work`
    free = np.flatnonzero(work.params.std > 0)
    indices, seeds = _frame_indices(work, markers, frames, progress)
    problem = _Problem(work, markers[indices], seeds, free)
    if 3 * problem.n_obs < problem.n_x:
        raise CalibrationError(
            f"markers: {len(indices)} usable frame(s) give {3 * problem.n_obs} marker coordinates for {problem.n_x} unknowns "
            f"({len(free)} parameters + {work.nv} per frame); give more frames, with more markers seen"
        )
    scale_m = 3.0 * work.marker_std if robust_scale_m is None else np.full(work.n_markers, float(robust_scale_m))

    x, early_refit, iterations = None, True, 0
    if len(indices) > _WARM_START_FRAMES:
        # many frames: solve a spread-out subset first, then start every frame from its parameters
        subset = farthest_point_sampling(pose_features(work, seeds), _WARM_START_FRAMES)
        sub = _Problem(work, markers[indices[subset]], seeds[subset], free)
        x_sub, iterations, _ = _solve(sub, robust, scale_m, progress, max_iterations)
        x = problem.x0()
        x[problem.n_v :] = x_sub[sub.n_v :]
        every = np.arange(problem.n_frames)
        x = problem.reseed(x, every, problem.fit_poses(x, every, seeds, SEED_ITERATIONS)[0])
        early_refit = False
    x, used, converged = _solve(problem, robust, scale_m, progress, max_iterations - iterations, x, early_refit)
    iterations += used
    x = _keep_conventions(problem, x, initial)
    warnings: list[str] = [base_warning] if base_warning else []
    if not converged:
        warnings.append(
            f"the solver stopped after {max_iterations} evaluations before converging"
            + (" (the robust weights kept moving)" if robust else "")
            + "; the estimate may be off: raise max_iterations"
        )
    p_hat = problem.params(x)
    qs = problem.poses(x)
    residuals = problem.marker_residuals(x)
    pseudo = 0.5 * float(np.sum(problem.coupling_residuals(x) ** 2) + np.sum(problem.prior_residuals(x) ** 2))
    cost = _robust_cost(robust, residuals, problem.inv_sigma, scale_m[problem.marker_of]) + pseudo
    n_params = len(p_hat)
    information = np.zeros((n_params, n_params))
    information[np.ix_(free, free)], pose_var = problem.information(x)
    covariance = np.zeros((n_params, n_params))
    cov_free = np.linalg.inv(information[np.ix_(free, free)] + np.diag(problem.prior_rows**2))
    covariance[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))

    prm = work.params
    at_bound = np.zeros(n_params, dtype=bool)
    span = prm.upper[free] - prm.lower[free]
    tol = 1e-6 * np.where(np.isfinite(span), span, 1.0)
    at_bound[free] = (p_hat[free] <= prm.lower[free] + tol) | (p_hat[free] >= prm.upper[free] - tol)
    for k in np.flatnonzero(at_bound):
        warnings.append(f"parameter '{prm.names[k]}' ends on its bound, and its std ignores the bound; widen min/max if the bound is wrong")

    work.set_params(p_hat)
    directions = tuple(prior_decided_directions(work, qs=qs, visible=problem.visible, information=information))
    prior_decided = np.zeros(n_params, dtype=bool)
    for d in directions:
        for name, _ in d.parameters:
            prior_decided[prm.index(name)] = True
    # the residuals' own noise level: sqrt(chi-square / degrees of freedom), 1 when noise.marker_std is right
    weighted = residuals * problem.row_scale()[:, None]
    noise_ratio = float(np.sqrt((float(np.sum(weighted**2)) + 2.0 * pseudo) / (problem.n_rows - problem.n_x)))
    diagnostics = []
    if not 1.0 / _NOISE_RATIO_WARNING < noise_ratio < _NOISE_RATIO_WARNING:
        configured = float(np.median(work.marker_std))
        diagnostics.append(
            f"the marker residuals are {noise_ratio:.2f} x the configured noise (about {1000 * noise_ratio * configured:.1f} mm "
            f"against noise.marker_std {1000 * configured:.1f} mm): the posterior stds assume the configured noise, the "
            "joint motion checks use the residuals' level; "
            + (
                "set noise.marker_std nearer the data's" if noise_ratio < 1
                else "check noise.marker_std, outliers (robust loss) or the model"
            )
        )
    # per-frame pose noise at the residuals' level; the median: a few near-blind frames must not hide the motion
    noise_var = noise_ratio**2 * np.median(pose_var, axis=0)  # (nv,)
    motion = _joint_motion(work, qs, noise_var)
    undetermined = _undetermined_joints(work, noise_var)
    warnings = diagnostics + _motion_warnings(work, motion, undetermined, min_range_rad) + warnings
    count = np.bincount(problem.marker_of, minlength=work.n_markers)
    square = np.bincount(problem.marker_of, np.sum(residuals**2, axis=1), minlength=work.n_markers)
    rms = np.where(count > 0, np.sqrt(square / np.maximum(count, 1)), np.nan)
    unseen = [n for n, c in zip(work.marker_names, count) if c == 0]
    if unseen:
        warnings.append(f"markers {unseen} are not seen in the frames used: their offsets stay at the prior")
    weights = np.zeros((len(indices), work.n_markers))
    weights[problem.frame_of, problem.marker_of] = problem.weights
    marker_std = _marker_noise(problem, x, residuals)
    filter_covariance = identifiable_covariance(work, information)

    return CalibrationResult(
        model=calibrated_model(work, p_hat, covariance, filter_covariance, marker_std),
        params=p_hat,
        std=std,
        initial=initial,
        prior=work.params.values.copy(),
        covariance=covariance,
        information=information,
        at_bound=at_bound,
        prior_decided=prior_decided,
        frames=indices,
        q=qs,
        rms_m=rms,
        cost=cost,
        solver_s=time.perf_counter() - start,
        unidentified=[d.describe() for d in directions],
        directions=directions,
        warnings=warnings,
        joint_motion=motion,
        undetermined=tuple(name for name, flag in zip(work.joint_names, undetermined) if flag),
        noise_ratio=noise_ratio,
        weights=weights,
        robust=robust,
        iterations=iterations,
        filter_covariance=filter_covariance,
        marker_std_m=marker_std,
    )


def _keep_conventions(problem: _Problem, x: Array, initial: Array) -> Array:
    """x with the parameters' move from `initial` (P,) along the directions the data leave to the priors undone, poses refitted.

    Those directions are conventions (where the zero pose puts a lone marker, the base about an
    axis nothing sees: `identifiability.told_part`); the solve drifts along them through the
    nonlinearity, which turns the tracked angles' zeros away from the config's (a 20-frame
    solve of the index finger: mcp_abd 3-5x the true model's error even once refined on a
    recording). The parameters are clipped to their bounds.
    """
    work, free = problem.model, problem.free
    information = np.zeros((len(initial), len(initial)))
    information[np.ix_(free, free)] = problem.information(x)[0]
    told = initial + told_part(work, problem.params(x) - initial, information=information)
    x = x.copy()
    x[problem.n_v :] = np.clip(told, work.params.lower, work.params.upper)[free]
    every = np.arange(problem.n_frames)
    return problem.reseed(x, every, problem.fit_poses(x, every, problem.poses(x), SEED_ITERATIONS)[0])


def _marker_noise(problem: _Problem, x: Array, residuals: Array) -> Array:
    """Each marker's noise std (M,) [m] from its residuals (K, 3) at the optimum, robustly.

    An observation's squared residual has expectation σ² (3 - l_k), l_k its leverage (the share of
    its 3 coordinates its frame's pose absorbs: the trace of its rows of J A^-1 J', A = J'J of the
    frame). σ_m² = median_k(|r_k|² / (3 - l_k)) · 3 / median(χ²₃) over the marker's observations:
    an outlier moves a median little.
    """
    jq, _ = problem.frame_jacobians(x, limits=False)  # (N, 3M + n_c, nv), whitened rows
    a = jq.transpose(0, 2, 1) @ jq
    m = problem.model.n_markers
    rows = jq[:, : 3 * m].reshape(problem.n_frames, m, 3, problem.nv)
    a_pinv = np.linalg.pinv(a, rcond=1e-10, hermitian=True)  # (N, nv, nv)
    leverage = np.einsum("fmkv,fvw,fmkw->fm", rows, a_pinv, rows)[problem.frame_of, problem.marker_of]  # (K,)
    ratio = np.sum(residuals**2, axis=1) / np.maximum(3.0 - leverage, 0.5)
    median_chi2 = float(chi2.ppf(0.5, 3)) / 3.0
    out = np.full(m, np.nan)
    for k in range(m):
        mine = problem.marker_of == k
        if mine.any():
            out[k] = np.sqrt(np.median(ratio[mine]) / median_chi2)
    return out


# where the data put a fixed base -----------------------------------------------------------------

_BASE_PRIOR_SIGMAS = 3.0  # a prior further than this many stds from the data's base pose is re-centred ...
_BASE_PRIOR_FIT_NOISES = 3.0  # ... unless the markers fit with the base at the prior to this many marker stds (RMS)
_BASE_ALIGN_FRAMES = 8
_BASE_ALIGN_STARTS = 6


def _base_prior_from_data(model: MarkerModel, markers: Array) -> tuple[MarkerModel, str | None]:
    """A copy of the model; for a fixed base whose prior lies far from where the markers put it, re-centred there.

    Recordings come in the capture system's frame, rarely the URDF's. The model is solved as if its
    base were floating (IK from rigidly aligned starts, the best of several joint starts) on a few
    frames; the root pose that fits best is compared with `base.prior`. When the markers do not fit
    with the base at the prior (RMS above `_BASE_PRIOR_FIT_NOISES` marker stds: a tight, calibrated
    prior is meant even where the aligned root, weakly told about the finger's axis, lies many of
    its stds away) and the root is beyond `_BASE_PRIOR_SIGMAS` stds, the prior cannot be meant:
    its mean moves there (stds kept), with a warning.
    """
    prm = model.params
    if model.floating or prm.base.stop == prm.base.start:
        return model.with_params(model.p), None
    visible = ~np.isnan(markers).any(axis=2)
    candidates = np.flatnonzero(visible.sum(axis=1) >= 3)
    if candidates.size == 0:
        return model.with_params(model.p), None
    config = model.config
    floating = MarkerModel(replace(config, base=replace(config.base, mode="floating"), covariance=None), model.p[prm.base.stop :])
    rng = np.random.default_rng(0)
    best_rms, best_root = np.inf, None
    fixed_rms = []  # per frame, the best fit with the base at its prior
    for k in candidates[np.linspace(0, candidates.size - 1, min(_BASE_ALIGN_FRAMES, candidates.size)).astype(int)]:
        starts = [floating.neutral()] + [floating.random_configuration(rng, margin=0.1) for _ in range(_BASE_ALIGN_STARTS - 1)]
        for q0 in starts:
            fit = solve_ik(floating, markers[k], q0=align_base(floating, markers[k], q0))
            if fit.rms_m < best_rms:
                best_rms, best_root = fit.rms_m, pin.XYZQUATToSE3(fit.q[:7])
        fixed_rms.append(min(solve_ik(model, markers[k], q0=q0[7:]).rms_m for q0 in starts))
    assert best_root is not None  # some candidate frame's fit has a finite RMS
    if np.median(fixed_rms) <= _BASE_PRIOR_FIT_NOISES * float(np.max(model.marker_std)):
        return model.with_params(model.p), None  # the markers fit with the base at its prior: it is meant
    prior = config.base.prior
    prior_rot = pin.rpy.rpyToMatrix(np.array(prior.rpy))
    offset = np.abs(best_root.translation - np.array(prior.xyz)) / np.maximum(prior.std_xyz, 1e-12)
    turn = np.abs(pin.log3(prior_rot.T @ best_root.rotation)) / np.maximum(prior.std_rot, 1e-12)
    sigmas = max(offset.max(), turn.max())
    if sigmas <= _BASE_PRIOR_SIGMAS:
        return model.with_params(model.p), None
    xyz = vec3(best_root.translation)
    rpy = vec3(pin.rpy.matrixToRpy(best_root.rotation))
    values = model.p.copy()
    values[0:3], values[3:6] = xyz, 0.0
    moved = model.with_params(values, base=replace(config.base, prior=replace(prior, xyz=xyz, rpy=rpy)))
    warning = (
        f"base.prior: the markers put the base at xyz {np.round(xyz, 3).tolist()} m, rpy {np.round(rpy, 3).tolist()} rad, "
        f"{sigmas:.0f} stds from the prior: the prior is centred there (its stds kept); "
        "write the capture frame's base pose in base.prior to silence this"
    )
    return moved, warning


# diagnostics and the calibrated model -----------------------------------------------------------


def _joint_spans(model: MarkerModel) -> Array:
    """Width (n_joints,) of each tracked joint's limits [rad] or [m].

    2π for a continuous joint, the body's size for an unbounded prismatic one.
    """
    out = np.empty(len(model.joint_names))
    for n, name in enumerate(model.joint_names):
        joint = model.pin_model.joints[model.pin_model.getJointId(name)]
        span = model.upper[joint.idx_q] - model.lower[joint.idx_q] if joint.nq == 1 else 2.0 * np.pi
        if not np.isfinite(span):
            span = model.size_m if model.config.urdf_info.joints[name].type == "prismatic" else 2.0 * np.pi
        out[n] = span
    return out


def _undetermined_joints(model: MarkerModel, noise_var: Array) -> npt.NDArray[np.bool_]:
    """(n_joints,) True where the markers do not determine a joint frame by frame.

    That is, its typical per-frame std given the parameters (noise_var (nv,), markers and
    couplings) is at least that of a uniform spread over its limits, span / sqrt(12): one frame's
    markers tell no more about it than its limits do.
    """
    std = np.sqrt(noise_var[[model.joint_tangent_index(name) for name in model.joint_names]])
    return std >= _joint_spans(model) / np.sqrt(12.0)


def _joint_motion(model: MarkerModel, qs: Array, noise_var: Array) -> Array:
    """Range of motion (n_joints,) of each tracked joint over poses qs (N, nq), the pose noise variance noise_var (nv,) removed.

    sqrt(12 max(0, var(estimates) - c noise_var)): the width of a uniform spread with the
    variance the motion itself has, c = 1 + 2 sqrt(2 / (N - 1)) the two-sigma top of the sample
    variance that noise alone gives (so noisy poses do not pass for motion). Angles of continuous
    joints about their circular mean.
    """
    values = np.array([model.joint_values(q) for q in qs])  # (N, n_joints)
    out = np.empty(len(model.joint_names))
    for n, name in enumerate(model.joint_names):
        joint = model.pin_model.joints[model.pin_model.getJointId(name)]
        v = values[:, n]
        if joint.nq == 2:  # continuous: about the circular mean
            mean = np.arctan2(np.sin(v).mean(), np.cos(v).mean())
            v = np.angle(np.exp(1j * (v - mean)))
        noise = noise_var[model.joint_tangent_index(name)]
        spread = np.var(v, ddof=1) - (1.0 + 2.0 * np.sqrt(2.0 / (len(v) - 1))) * noise if len(v) > 1 else 0.0
        out[n] = np.sqrt(12.0 * max(spread, 0.0))
    return out


def _motion_warnings(model: MarkerModel, ranges: Array, undetermined: npt.NDArray[np.bool_], min_range_rad: float) -> list[str]:
    """One line for the joints the markers do not determine frame by frame, one warning per other joint that barely moves."""
    warnings = []
    if undetermined.any():
        names = ", ".join(name for name, flag in zip(model.joint_names, undetermined) if flag)
        warnings.append(
            f"joints not determined frame by frame by the markers (one frame's markers tell no more about them than their limits: "
            f"too few markers beyond them, or too close): {names}; what their motion would reveal is left to the priors"
            + ("/couplings" if model.config.couplings else "")
        )
    for name, span, blind in zip(model.joint_names, ranges, undetermined):
        if blind:
            continue
        if model.config.urdf_info.joints[name].type == "prismatic":
            i = model.pin_model.joints[model.pin_model.getJointId(name)].idx_q
            limits = model.upper[i] - model.lower[i]
            least = 0.1 * (limits if np.isfinite(limits) else model.size_m)
            if span < least:
                warnings.append(
                    f"joint '{name}' moves only {1000 * span:.1f} mm beyond its pose noise over the frames used (< {1000 * least:.1f} mm): "
                    "what its motion would reveal is left to the priors; record a wider motion or more frames"
                )
        elif span < min_range_rad:
            warnings.append(
                f"joint '{name}' moves only {np.degrees(span):.1f} deg beyond its pose noise over the frames used "
                f"(< {np.degrees(min_range_rad):.0f} deg): "
                "what its motion would reveal is left to the priors; record a wider motion or more frames"
            )
    return warnings


def calibrated_model(
    model: MarkerModel, p: Array, covariance: Array, filter_covariance: Array | None = None, marker_std: Array | None = None
) -> MarkerModel:
    """The model whose config holds the estimates `p` (P,) as initial values and posterior stds as prior stds.

    A fixed base's prior becomes the estimated pose (R_prior·exp(r) as rpy, r reset to 0), its
    rotation std that of the rotation vector about the new prior (J_r(r) Σ_r J_r'). A marker's
    single std is the largest posterior std of its three offset coordinates. `filter_covariance`
    (P, P), re-expressed the same way, becomes the model's `param_covariance`; `marker_std` (M,)
    [m], where finite, its noise (at least `NOISE_FLOOR` of the configured one).
    """
    cfg = model.config
    prm = model.params
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    values = p.copy()
    changes: dict[str, Any] = {}  # ModelConfig fields by name
    if not model.floating:
        r = p[3:6]
        rotation = pin.rpy.rpyToMatrix(np.array(cfg.base.prior.rpy)) @ pin.exp3(r)
        jr = pin.Jexp3(r)
        std_rot = np.sqrt(np.maximum(np.diag(jr @ covariance[3:6, 3:6] @ jr.T), 0.0))
        std_rot[prm.std[3:6] == 0] = 0.0  # a held rotation stays held
        prior = replace(
            cfg.base.prior,
            xyz=vec3(p[0:3]),
            rpy=vec3(pin.rpy.matrixToRpy(rotation)),
            std_xyz=vec3(std[0:3]),
            std_rot=vec3(std_rot),
        )
        changes["base"] = replace(cfg.base, prior=prior)
        values[3:6] = 0.0
        if filter_covariance is not None:
            turn = np.eye(len(p))
            turn[3:6, 3:6] = jr
            filter_covariance = turn @ filter_covariance @ turn.T
    changes["segments"] = tuple(
        replace(s, init=float(v), std=float(e)) for s, v, e in zip(cfg.segments, p[prm.segments], std[prm.segments])
    )
    offsets, offset_std = p[prm.offsets].reshape(-1, 3), std[prm.offsets].reshape(-1, 3)
    changes["markers"] = tuple(
        replace(m, offset=vec3(o), std=float(e.max())) for m, o, e in zip(cfg.markers, offsets, offset_std)
    )
    if marker_std is not None:  # at most halving the configured noise: the frames used fit better than the others will
        changes["marker_std"] = tuple(
            max(float(s), NOISE_FLOOR * c) if np.isfinite(s) and s > 0 else c for s, c in zip(marker_std, cfg.marker_std)
        )
    covariance_out = None if filter_covariance is None else 0.5 * (filter_covariance + filter_covariance.T)
    return model.with_params(values, covariance=covariance_out, **changes)
