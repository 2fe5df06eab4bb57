"""Calibration from a whole recording: the parameters that make the tracking filter predict the markers best.

The joint MAP over p and one pose per frame (`calibration.calibrate`) is inconsistent at
realistic noise: the poses are nuisance parameters that grow with the data (errors in variables,
the Neyman–Scott problem), so its error stops at a bias of order σ² (the index finger's DIP length
−2 to −4 mm at 3 mm noise) however many frames it sees. A recording links its frames by motion;
the jerk-model filter then integrates every pose out, and its log-likelihood

    log p(y_1 .. y_T | p) = Σ_t log N(ν_t; 0, S_t)        (prediction-error decomposition)

is the marginal likelihood of the markers given p under the motion model. Maximising it (plus
the prior) is the prediction-error method: consistent, since no pose is fitted alone — each is
predicted from the others. Here:

- start: the joint MAP on a spread-out subset (fast, near the answer) and the jerk model tuned
  there by maximum likelihood;
- variables: the identifiable directions only (`identifiability.identifiable_covariance`: the
  ones left to the priors are conventions and stay), scaled by the subset's posterior std;
- Gauss–Newton on the filter's whitened innovations: their Jacobian by forward differences (one
  filter pass per direction), kept while the steps gain (a chord method, one pass a step) and
  taken once more where they stop; a step is halved until the likelihood rises. The posterior
  is the per-frame information at the filtered poses with the prior — a conservative bound (the
  motion model tells more).

Cost: about 2 (1 + directions) + 10 filter passes, linear in frames (the index finger: 27
directions, 16 s for 10,000 frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .ekf import JerkEKF
from .identifiability import identified_directions
from .model import MarkerModel

if TYPE_CHECKING:
    from .calibration import CalibrationResult

Array = npt.NDArray[np.float64]

MAX_ITERATIONS = 10  # a chord iteration costs one or two filter passes
MAX_JACOBIANS = 2  # each costs a filter pass per identifiable direction
STEP_TOLERANCE = 0.05  # a step below this many posterior stds in every direction has converged
DIFFERENCE_STEP = 0.2  # forward-difference step, in the start's posterior stds


@dataclass(frozen=True)
class RecordingFit:
    """What `fit_recording` found.

    Attributes:
        params: Parameters (P,) at the maximum.
        log_likelihood: The filter's log-likelihood of the recording there [-].
        iterations: Gauss–Newton iterations.
        passes: Filter passes over the recording.
    """

    params: Array
    log_likelihood: float
    iterations: int
    passes: int


class _InnovationEKF(JerkEKF):
    """A JerkEKF that keeps each frame's predicted marker positions (and, asked, what whitens its innovation)."""

    def __init__(self, model: MarkerModel, n_frames: int, keep_whitening: bool, **options) -> None:
        super().__init__(model, **options)
        self.frame = -1
        self.predicted = np.full((n_frames, model.n_markers, 3), np.nan)
        self.keep_whitening = keep_whitening
        if keep_whitening:
            self.p_qq = np.zeros((n_frames, self.nv, self.nv))
            self.jacobians = np.zeros((n_frames, model.n_markers, 3, self.nv))
            self.used = np.zeros((n_frames, model.n_markers), dtype=bool)

    def _measure(self, t: float, frame: Array) -> tuple:
        if self.keep_whitening:
            self.p_qq[self.frame] = self.cov[: self.nv, : self.nv]  # before the update changes it
        out = super()._measure(t, frame)
        positions, jac = self._predicted
        self.predicted[self.frame] = positions
        if self.keep_whitening:
            self.jacobians[self.frame] = jac
            self.used[self.frame] = out[0]
        return out


def _run(model: MarkerModel, times: Array, markers: Array, keep_whitening: bool, **options) -> _InnovationEKF:
    ekf = _InnovationEKF(model, len(times), keep_whitening, **options)
    for k, (t, frame) in enumerate(zip(times, markers)):
        ekf.frame = k
        ekf.step(t, frame)
    return ekf


class _Whitening:
    """Each updated frame's innovation y - h(q_pred) on its used markers, whitened by its S = H P H' + R (as the base run had them)."""

    def __init__(self, run: _InnovationEKF, markers: Array) -> None:
        self.frames, self.rows, self.inverse_roots = [], [], []
        variance = run.variance
        for k in np.flatnonzero(run.used.any(axis=1) & ~np.isnan(run.predicted[:, 0, 0])):
            used = np.flatnonzero(run.used[k])
            h = run.jacobians[k, used].reshape(-1, run.nv)
            s = h @ run.p_qq[k] @ h.T + np.diag(np.repeat(variance[used], 3))
            self.frames.append(k)
            self.rows.append(used)
            self.inverse_roots.append(np.linalg.inv(np.linalg.cholesky(s)))
        self.markers = markers

    def residuals(self, predicted: Array) -> Array:
        """Whitened innovations (n_e,) of a run's predicted positions (T, M, 3) (0 where a run lost a frame)."""
        out = []
        for k, used, root in zip(self.frames, self.rows, self.inverse_roots):
            nu = (self.markers[k, used] - predicted[k, used]).reshape(-1)
            out.append(root @ np.nan_to_num(nu))
        return np.concatenate(out) if out else np.zeros(0)


def fit_recording(
    model: MarkerModel,
    times: npt.ArrayLike,
    markers: npt.ArrayLike,
    information: Array,
    iterations: int = MAX_ITERATIONS,
    progress=None,
    **options,
) -> RecordingFit:
    """Maximise the filter's log-likelihood of a recording plus the prior over the model's parameters.

    Gauss–Newton on the whitened innovations (the prediction-error method): the Jacobian by
    forward differences of the innovations (one filter pass per identifiable direction, through
    the filter's own predictions; that pass's whitening and used markers held), kept while the
    steps gain (a chord method: a pass or two per step), and taken anew once where they stop
    (`MAX_JACOBIANS`); each step is halved until the filter's log-likelihood plus the prior rises.

    Args:
        model: Its `p` is the start (e.g. a subset's joint MAP), its `params` the prior.
        times: Frame times (T,) [s], increasing.
        markers: Frames (T, M, 3) [m], NaN = missing.
        information: The start's data information on p (P, P) (`CalibrationResult.information`):
            it says which directions the data tell, and scales them.
        iterations: Most Gauss–Newton iterations.
        progress: Optional `progress(stage, done, total)`.
        **options: As `JerkEKF` (`jerk_psd` tuned to the recording, `marker_std`).
    """
    times, markers = np.asarray(times, dtype=float), np.asarray(markers, dtype=float)
    work = model.with_params(model.p)  # a private copy: set_params below never reaches the caller
    prm = model.params
    directions, ratios = identified_directions(model, information)
    basis = directions / np.sqrt(1.0 + ratios)  # (P, r): each one posterior std of the start
    r = basis.shape[1]
    free = prm.std > 0
    prior_info = np.zeros(len(prm.std))
    prior_info[free] = 1.0 / prm.std[free] ** 2
    prior_z = basis.T @ (prior_info[:, None] * basis)  # (r, r)
    lower, upper = prm.lower, prm.upper
    passes = 0
    if r == 0:
        return RecordingFit(model.p.copy(), float("nan"), 0, 0)

    def run(p: Array, keep_whitening: bool = False) -> _InnovationEKF:
        nonlocal passes
        passes += 1
        work.set_params(p)
        return _run(work, times, markers, keep_whitening, **options)

    def objective(p: Array, ekf: JerkEKF) -> float:
        return ekf.log_likelihood - 0.5 * float(np.sum(prior_info * (p - prm.values) ** 2))

    p = np.clip(model.p.copy(), lower, upper)
    base = run(p, keep_whitening=True)
    value = objective(p, base)
    done, jacobians, need_jacobian, at_p = 0, 0, True, False
    while done < iterations:
        if need_jacobian:  # the Jacobian at p; kept for the next steps while they gain (a chord method)
            whitening = _Whitening(base, markers)
            e = whitening.residuals(base.predicted)
            jacobian = np.empty((len(e), r))
            for j in range(r):
                if progress is not None:
                    progress("refining on the recording", j, r)
                moved = run(np.clip(p + DIFFERENCE_STEP * basis[:, j], lower, upper))
                jacobian[:, j] = (whitening.residuals(moved.predicted) - e) / DIFFERENCE_STEP
            jacobians, need_jacobian, at_p = jacobians + 1, False, True
            metric = jacobian.T @ jacobian + prior_z
        e = whitening.residuals(base.predicted)
        gradient = jacobian.T @ e + basis.T @ (prior_info * (p - prm.values))  # of 1/2 |e|² + the prior's
        step = -np.linalg.solve(metric, gradient)
        done += 1
        for _ in range(6):  # halve until the likelihood rises
            trial = np.clip(p + basis @ step, lower, upper)
            trial_run = run(trial, keep_whitening=True)
            trial_value = objective(trial, trial_run)
            if trial_value > value:
                p, base, value, at_p = trial, trial_run, trial_value, False
                break
            step = 0.5 * step
        small = bool(np.all(np.abs(step) <= STEP_TOLERANCE * np.sqrt(np.diag(np.linalg.inv(metric)))))
        if at_p or small:  # no gain, or converged: done if the Jacobian was this point's, else take it here once more
            if at_p or jacobians >= MAX_JACOBIANS:
                break
            need_jacobian = True
    return RecordingFit(p, base.log_likelihood, done, passes)


def filtered_poses(model: MarkerModel, times: Array, markers: Array, **options) -> tuple[Array, npt.NDArray[np.bool_]]:
    """The filter's poses (T, nq) and the markers it used (T, M) over a recording, on `model`."""
    ekf = JerkEKF(model, **options)
    qs = np.empty((len(times), model.nq))
    used = np.zeros(markers.shape[:2], dtype=bool)
    for k, (t, frame) in enumerate(zip(times, markers)):
        estimate = ekf.step(t, frame)
        qs[k], used[k] = estimate.q, estimate.used
    return qs, used


RECORDING_START_FRAMES = 200  # spread-out frames of the joint solve that starts a whole-recording calibration
TUNE_SECONDS = 20.0  # of the recording, what the jerk model is tuned on


def calibrate_recording(
    model: MarkerModel,
    markers: npt.ArrayLike,
    times: npt.ArrayLike,
    robust: str | None = None,
    robust_scale_m: float | None = None,
    progress=None,
    max_iterations: int = 300,
    min_range_rad: float | None = None,
) -> "CalibrationResult":
    """`calibrate(model, markers, frames="all", times=times)`: every frame of a recording, consistently.

    The joint solve on `RECORDING_START_FRAMES` spread-out frames starts it (its diagnostics, frames
    and poses are the result's), the jerk model is tuned there, then `fit_recording` maximises the
    filter's likelihood of every frame. The posterior is the per-frame information at the filtered
    poses of every frame the filter used, with the prior.
    """
    import time as wallclock
    from dataclasses import replace

    from .calibration import DEFAULT_MIN_RANGE_RAD, _check_markers, calibrate, calibrated_model
    from .errors import CalibrationError
    from .identifiability import frame_information, identifiable_covariance
    from .sources.base import MarkerData
    from .tracking import tune_jerk_psd

    start = wallclock.perf_counter()
    markers = _check_markers(model, markers)
    times = np.asarray(times, dtype=float)
    n_start = min(RECORDING_START_FRAMES, len(markers))
    first = calibrate(model, markers, frames=n_start, robust=robust, robust_scale_m=robust_scale_m, progress=progress,
                      max_iterations=max_iterations, min_range_rad=DEFAULT_MIN_RANGE_RAD if min_range_rad is None else min_range_rad)
    if times.shape != (len(markers),) or not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0) or times[-1] <= times[0]:
        raise CalibrationError(
            f"times: give one non-decreasing time in s per frame ({len(markers)}), the recording's timestamps; or calibrate from N frames (--frames N)"
        )
    begin = _with_prior_stds(first.model, model)  # at the start's estimate (its parametrisation), with the input's prior widths
    data = MarkerData(times, markers, model.marker_names, (len(times) - 1) / float(times[-1] - times[0]))
    _, scale = tune_jerk_psd(begin, data.head(TUNE_SECONDS))
    psd = begin.jerk_psd * scale
    fit = fit_recording(begin, times, markers, first.information, progress=progress, jerk_psd=psd)
    # the posterior: per-frame information at the filtered poses (conservative), the prior of the input model
    begin.set_params(fit.params)
    qs, used = filtered_poses(begin, times, markers, jerk_psd=psd)
    rows = used.any(axis=1)
    work = begin.with_params(fit.params)
    information = frame_information(work, fit.params, qs[rows], used[rows].astype(float))
    prm = begin.params
    free = np.flatnonzero(prm.std > 0)
    covariance = np.zeros_like(information)
    cov_free = np.linalg.inv(information[np.ix_(free, free)] + np.diag(1.0 / prm.std[free] ** 2))
    covariance[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    filter_covariance = identifiable_covariance(work, information)
    return replace(
        first,
        model=calibrated_model(work, fit.params, covariance, filter_covariance),
        params=fit.params,
        std=np.sqrt(np.maximum(np.diag(covariance), 0.0)),
        covariance=covariance,
        information=information,
        filter_covariance=filter_covariance,
        recording_frames=int(rows.sum()),
        solver_s=wallclock.perf_counter() - start,
    )


def _with_prior_stds(calibrated: MarkerModel, prior: MarkerModel) -> MarkerModel:
    """`calibrated` (its values, base pose and noise) with the prior stds of `prior`: a wide prior centred at the estimate."""
    from dataclasses import replace

    cfg, old = calibrated.config, prior.config
    base = replace(cfg.base, prior=replace(cfg.base.prior, std_xyz=old.base.prior.std_xyz, std_rot=old.base.prior.std_rot))
    segments = tuple(replace(s, std=o.std) for s, o in zip(cfg.segments, old.segments))
    markers = tuple(replace(m, std=o.std) for m, o in zip(cfg.markers, old.markers))
    return calibrated.with_params(calibrated.p, base=base, segments=segments, markers=markers)
