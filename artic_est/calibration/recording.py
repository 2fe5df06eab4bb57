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

- start: the joint MAP on a spread-out subset (fast, near the answer), its conventions the input's
  (where the zero pose puts a lone marker: the joint MAP drifts there, `identifiability.on_conventions`
  undoes it, a far turn about a joint as a turn); the jerk model is tuned there by maximum likelihood,
  one scale and then each coordinate's (`tune_coordinates`: the motion model is the fit's referee, and a compromise between
  joints that move unlike one another biases it along the weakly told directions), and each
  coordinate's again where the first whole stage ends (densities tuned at the joint solve's
  errors-in-variables bias keep the fit there: fitted from the truth with them, the index finger's
  DIP length came +1.6 ± 0.4 mm long over 30 recordings of 2,000 frames, −0.1 ± 0.4 with the truth's);
- variables: the identifiable directions only, scaled by the subset's posterior std;
- Gauss–Newton on the filter's whitened innovations in `stages` (a quarter of a recording of 8,000
  frames or more, then all of it three times; on a recording of `THOROUGH_FRAMES` or more, after the first whole
  stage in a basis scaled by the whole recording's information, along the likelihood's own gradient, and up to
  `EXTRA_STAGES` more while they gain), each with the markers the filter uses at its start held (a pass with
  nothing gated is smooth in p; the likelihood counts a gated marker as one at the gate, so that gating changes it
  continuously) and the Jacobian by forward differences (one filter pass per direction, the passes
  stepped together (`Lockstep`) and forked over up to two processes), Broyden-updated between; a step is
  halved until the likelihood rises (from a far start, `refine`'s: climbed again from a basis scaled
  where it ended while the last stage still gained). The posterior is the recording's per-frame information at the filtered
  poses with the prior.

Cost: about (3 + k) · (2 + directions) + 1/4 · directions + 40 filter passes (k ≤ `EXTRA_STAGES`), linear in
frames, all but ~7 of them held passes in lockstep at 1/4 (a batch) to 1/2 (alone) of a filter pass's time (the
index finger: 27 directions, 10,000 frames in 18.7 s on 2 cores), and the densities' 3 · (2 nv + 2) held passes over the first
20 s, then 2 · (2 nv + 2) again (1-2 s on a finger; ~57 s at the start on the 26-coordinate hand plugin).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..tracking.ekf import JerkEKF
from .identifiability import frame_information, identified_directions, prior_root
from .recording_passes import _Passes, _Whitening

if TYPE_CHECKING:
    from ..sources.base import MarkerData
    from . import CalibrationResult

Array = npt.NDArray[np.float64]

MAX_ITERATIONS = 10  # per stage; a step costs one or two filter passes
MIN_STAGE_FRAMES = 2000  # a first stage on a quarter of the recording needs at least these
STEP_TOLERANCE = 0.05  # a step below this many posterior stds in every direction has converged
DIFFERENCE_STEP = 0.2  # forward-difference step, in the basis' posterior stds (the start's, after the re-tune the recording's)
MAX_RESTARTS = 3  # climbs after the first from a far start, each from a basis taken anew where the last one ended
RESTART_GAIN = 1.0  # a climb whose last stage gained this much [nats] was still rising: climb again
EXTRA_STAGES = 4  # a thorough climb's: after its `stages`, most whole stages more while the last one gained STAGE_GAIN
STAGE_GAIN = 1.0  # [nats]
THOROUGH_FRAMES = 8000  # a re-tuned climb over this many frames or more is thorough (`_climb`)


@dataclass(frozen=True)
class RecordingFit:
    """What `fit_recording` found.

    Attributes:
        params: Parameters (P,) at the maximum.
        log_likelihood: The filter's log-likelihood of the recording there, a gated marker as one at the gate [-].
        iterations: Gauss–Newton steps.
        passes: Filter passes over the recording (or part of it).
        jerk_psd: The jerk spectral densities (nv,) the last stage ran with (`retune`'s), None if the options'.
    """

    params: Array
    log_likelihood: float
    iterations: int
    passes: int
    jerk_psd: Array | None = None


def stages(n: int, retuned: bool = False) -> list[int]:
    """Frames of each Gauss–Newton stage over a recording of n frames.

    A quarter of it first when that is long enough (cheap, and it comes near), then the whole of it
    twice: the likelihood is flat along the weakly told directions (a lone distal marker's), and
    a Jacobian carried from far stops short there — the second takes the Jacobian, the gating and
    the whitening anew where the first stopped. With the jerk densities `retuned` where the first whole
    stage ends, two more follow it.
    """
    return ([n // 4] if n // 4 >= MIN_STAGE_FRAMES else []) + [n, n] + ([n] if retuned else [])


def fit_recording(
    model: MarkerModel,
    times: npt.ArrayLike,
    markers: npt.ArrayLike,
    information: Array,
    iterations: int = MAX_ITERATIONS,
    progress=None,
    workers: int | None = None,
    covariance: Array | None = None,
    restarts: int = 0,
    retune=None,
    **options,
) -> RecordingFit:
    """Maximise the filter's log-likelihood of a recording plus the prior over the model's parameters.

    Gauss–Newton on the whitened innovations (the prediction-error method), in `stages`: each
    holds the markers the filter uses at its start (so a pass is smooth in p: none gated) and
    their whitening, takes the Jacobian by forward differences (one filter pass per identifiable
    direction, through the filter's own predictions), then steps with it, Broyden-updated from
    every pass (a pass or two per step); a step is halved until the log-likelihood plus the prior
    rises. While the last stage of a climb still gained `RESTART_GAIN`, the stages run again (up to
    `restarts` times) in the same directions, scaled by the recording's information where the
    climb ended: a basis scaled at a far start (a 20-frame calibration's) takes differences too
    coarse along the weakly told directions, and the climb stops short there (the index finger
    refined after 20 frames, 20 s fast: 23 nats short, the DIP length 9 mm off; climbed again, 0.3 mm).

    Args:
        model: Its `p` is the start (e.g. a subset's joint MAP), its `params` the prior.
        times: Frame times (T,) [s], increasing.
        markers: Frames (T, M, 3) [m], NaN = missing.
        information: The start's data information on p (P, P) (`CalibrationResult.information`):
            it says which directions the data tell, and scales them.
        iterations: Most Gauss–Newton steps per stage.
        progress: Optional `progress(stage, done, total)`.
        workers: Processes for the Jacobian's passes (default: up to 2 of the machine's cores).
        covariance: The prior's covariance (P, P) about `model.params.values`, e.g. a calibration's
            posterior (`MarkerModel.param_covariance`): p moves only in its range. Default
            diag(prior std²).
        restarts: Most climbs after the first (`MAX_RESTARTS` from a far start, e.g. `refine_on_recording`'s;
            0 from a near one, a whole-recording calibration's 200-frame joint solve).
        retune: Optional `retune(p)` -> the jerk spectral densities (nv,) tuned at the p where a climb's first whole
            stage ended, which the stages after it run with (`calibrate_recording`'s: densities tuned at a start the
            joint solve's errors-in-variables bias bent keep the fit bent).
        **options: As `JerkEKF` (`jerk_psd` tuned to the recording, `marker_std`).
    """
    times, markers = np.asarray(times, dtype=float), np.asarray(markers, dtype=float)
    prm = model.params
    directions, ratios = identified_directions(model, information, covariance=covariance)
    basis = directions / np.sqrt(1.0 + ratios)  # (P, r): each one posterior std of the start
    r = basis.shape[1]
    if r == 0:
        return RecordingFit(model.p.copy(), float("nan"), 0, 0, options.get("jerk_psd"))
    objective = _Objective(model, covariance)
    lower, upper = prm.lower, prm.upper

    passes = _Passes(model, times, markers, min(2, os.cpu_count() or 1) if workers is None else workers, r, options)
    try:
        p, steps, span = np.clip(model.p.copy(), lower, upper), 0, basis @ basis.T
        for climb in range(1 + restarts):
            if climb:  # the last climb was still rising: climb again, scaled where it ended
                basis = _recording_basis(passes, p, span)
            p, climbed, last_gain = _climb(passes, p, basis, objective, markers, iterations, progress, retune)
            steps += climbed
            if last_gain < RESTART_GAIN:
                break
        final = passes.run(p, len(times), keep_whitening=False)
    finally:
        passes.close()
    return RecordingFit(p, final.likelihood, steps, passes.count, passes.options.get("jerk_psd"))


PSD_STEPS = (0.5, 0.25, 0.125)  # `tune_coordinates`' sweeps: each one's step in log10 of a coordinate's scale
PSD_RANGE = 2.0  # how far it goes from the start's scale, in log10


def tune_coordinates(passes: _Passes, p: Array, psd: Array, frames: int, steps: tuple[float, ...] = PSD_STEPS) -> Array:
    """The jerk spectral density of each tangent coordinate (nv,) by maximum likelihood over the first `frames` frames at p.

    One scale for every coordinate (`tune_jerk_psd`) compromises between joints that move unlike
    one another, and the fit then bends the model along the directions the markers tell weakly
    to make the compromise's predictions fit (a thumb with a lone distal marker: the IP length
    6 mm off at 5σ, 36 nats above the truth; per coordinate, 0.5 mm). Each sweep steps every
    coordinate's log-scale to the peak of a parabola through ± its step (`PSD_STEPS`), the
    2 nv + 1 held passes in lockstep, and keeps the step where the likelihood rises.
    """
    held = passes.run(p, frames).used.copy()
    nv = len(psd)
    x = np.zeros(nv)
    for step in steps:
        trials = np.vstack([x, x + step * np.eye(nv), x - step * np.eye(nv)])
        _, likelihood = passes.held([p] * len(trials), frames, held, psd * 10.0 ** trials)
        base, up, down = likelihood[0], likelihood[1 : nv + 1], likelihood[nv + 1 :]
        curvature, slope = (up + down - 2.0 * base) / step**2, (up - down) / (2.0 * step)
        move = np.where(curvature < 0, -slope / np.where(curvature < 0, curvature, -1.0), 2.0 * step * np.sign(slope))
        move = np.clip(move, -2.0 * step, 2.0 * step)
        for _ in range(3):  # the coordinates' moves together: halve until the likelihood rises
            trial = np.clip(x + move, -PSD_RANGE, PSD_RANGE)
            _, value = passes.held([p], frames, held, (psd * 10.0**trial)[None])
            if value[0] > base:
                x = trial
                break
            move = 0.5 * move
    return psd * 10.0**x


def tuned_densities(
    model: MarkerModel, p: Array, head: MarkerData, psd: Array | None = None, steps: tuple[float, ...] = PSD_STEPS
) -> Array:
    """The jerk spectral density of each tangent coordinate (nv,) of the model at p, tuned on the recording's `head`
    from psd (nv,) (default: the model's scaled by maximum likelihood, `tune_jerk_psd`) by `tune_coordinates`'
    sweeps of `steps`."""
    if psd is None:
        from ..tracking.recording import tune_jerk_psd

        psd = model.jerk_psd * tune_jerk_psd(model.with_params(p), head)[1]
    passes = _Passes(model, head.times, head.markers, min(2, os.cpu_count() or 1), 2 * model.nv + 1, {"jerk_psd": psd})
    try:
        return tune_coordinates(passes, p, psd, len(head), steps)
    finally:
        passes.close()


class _Objective:
    """The log-likelihood plus the log-prior N(values, covariance) (default diag(prior std²)) of parameters p."""

    def __init__(self, model: MarkerModel, covariance: Array | None) -> None:
        self.values = model.params.values
        self.whiten = np.linalg.pinv(prior_root(model, covariance))  # (k, P): the prior is N(0, I) in whiten @ (p - values)
        self.information = self.whiten.T @ self.whiten  # (P, P)

    def __call__(self, p: Array, likelihood: float) -> float:
        return likelihood - 0.5 * float(np.sum((self.whiten @ (p - self.values)) ** 2))

    def prior_in(self, basis: Array, p: Array) -> tuple[Array, Array]:
        """The prior's information (r, r) and its cost's gradient (r,) at p in the variables p + basis z."""
        return basis.T @ self.information @ basis, basis.T @ (self.information @ (p - self.values))


def _recording_basis(passes: _Passes, p: Array, span: Array) -> Array:
    """The variables' basis (P, r) within span (P, P) (a basis' b b'), each direction one posterior std of the whole
    recording's information at p (`recording_information`, with the passes' densities)."""
    information = recording_information(passes.model, p, passes.times, passes.markers, **passes.options)[0]
    told, ratios = identified_directions(passes.model, information, covariance=span)
    return told / np.sqrt(1.0 + ratios)


def likelihood_gradient(differences: Array, jacobian: Array, step: float = DIFFERENCE_STEP) -> Array:
    """The log-likelihood's gradient (r,) in the variables z from its forward differences (r,) [nats] of `step` along
    each and the whitened innovations' Jacobian (n_e, r): each difference less its Gauss–Newton curvature term,
    -step²/2 |J_j|².

    The whitened innovations' gradient -J'e holds S (the innovations' covariance) at the stage's start; the
    likelihood also changes through S. Gauss–Newton on -J'e alone stops where J'e = 0, not at the likelihood's
    maximum: on the hand plugin each whole stage gained less than the last (153, 107, 82, 64, 54 nats).
    """
    return differences / step + 0.5 * step * np.sum(jacobian**2, axis=0)


def _climb(
    passes: _Passes, p: Array, basis: Array, objective: _Objective, markers: Array, iterations: int, progress, retune=None
) -> tuple[Array, int, float]:
    """`fit_recording`'s Gauss–Newton `stages` from p in the variables p + basis z (basis (P, r)); given `retune`, the
    stages after the first whole one with the densities `retune(p)` gives where it ended.

    A re-tuned climb over `THOROUGH_FRAMES` or more is thorough: after the re-tune it steps in a basis scaled by the
    whole recording's information there (`_recording_basis`: one of the start's stds is many of the recording's,
    and a forward difference that coarse stopped the hand plugin's fit 1,150 nats below the truth), along the
    likelihood's own gradient (`likelihood_gradient`), and it runs up to `EXTRA_STAGES` whole stages more while
    the last one gained `STAGE_GAIN`. On shorter recordings the three made Fig. 3's fit worse (200 frames: the
    worst parameter 1.04 -> 1.47 floors; 2,000: the DIP length 1.03 -> 1.29), at 10,000 (6 runs) better (1.07 -> 0.89).

    Returns:
        p at the end, the steps taken, and what the last stage gained in the objective [nats].
    """
    prm = passes.model.params
    lower, upper = prm.lower, prm.upper
    steps, gain = 0, 0.0
    sizes = stages(len(passes.times), retuned=retune is not None)
    thorough = retune is not None and len(passes.times) >= THOROUGH_FRAMES  # a refine climbs again as a whole instead
    for stage in range(len(sizes) + (EXTRA_STAGES if thorough else 0)):
        if stage >= len(sizes) and gain < STAGE_GAIN:
            break
        frames = sizes[min(stage, len(sizes) - 1)]
        if retune is not None and stage == len(sizes) - 2:  # where the first whole stage ended
            passes.set_psd(retune(p))
            if thorough:
                basis = _recording_basis(passes, p, basis @ basis.T)
        r = basis.shape[1]
        unbasis = np.linalg.pinv(basis)
        held = passes.run(p, frames).used.copy()
        base = passes.run(p, frames, held)
        value = start_value = objective(p, base.likelihood)
        whitening = _Whitening(base, markers[:frames])
        e = whitening.residuals(base.predicted)
        if progress is not None:
            progress("refining on the recording", 0, r)
        moved, moved_likelihood = passes.held(
            [np.clip(p + DIFFERENCE_STEP * basis[:, j], lower, upper) for j in range(r)], frames, held
        )
        jacobian = np.stack([(whitening.residuals(m) - e) / DIFFERENCE_STEP for m in moved], axis=1)
        # the likelihood's gradient beyond -J'e, from S's change with p (held fixed in the whitening), kept through the stage
        beyond = likelihood_gradient(moved_likelihood - base.likelihood, jacobian) + jacobian.T @ e if thorough else 0.0
        prior_z, prior_gradient = objective.prior_in(basis, p)
        for _ in range(iterations):
            metric = jacobian.T @ jacobian + prior_z
            step = np.linalg.solve(metric, beyond - jacobian.T @ e - prior_gradient)
            steps += 1
            gained = False
            for _ in range(6):  # halve until the likelihood rises
                trial = np.clip(p + basis @ step, lower, upper)
                trial_predicted, trial_likelihood = passes.held([trial], frames, held)
                trial_value = objective(trial, float(trial_likelihood[0]))
                moved_by = unbasis @ (trial - p)
                e_trial = whitening.residuals(trial_predicted[0])
                jacobian += np.outer(e_trial - e - jacobian @ moved_by, moved_by / float(moved_by @ moved_by))  # Broyden
                if trial_value > value:
                    p, value, e, gained = trial, trial_value, e_trial, True
                    prior_z, prior_gradient = objective.prior_in(basis, p)
                    break
                step = 0.5 * step
            if not gained or np.all(np.abs(step) <= STEP_TOLERANCE * np.sqrt(np.diag(np.linalg.inv(metric)))):
                break
        gain = value - start_value
    return p, steps, gain


def filtered_poses(model: MarkerModel, times: Array, markers: Array, **options) -> tuple[Array, npt.NDArray[np.bool_]]:
    """The filter's poses (T, nq) and the markers it used (T, M) over a recording, on `model`."""
    ekf = JerkEKF(model, **options)
    qs = np.empty((len(times), model.nq))
    used = np.zeros(markers.shape[:2], dtype=bool)
    for k, (t, frame) in enumerate(zip(times, markers)):
        estimate = ekf.step(t, frame)
        qs[k], used[k] = estimate.q, estimate.used
    return qs, used


def recording_information(model: MarkerModel, p: Array, times: Array, markers: Array, **options) -> tuple[Array, int]:
    """The data's information on p (P, P) of a recording, and the frames it comes from: per frame at the filter's poses
    (on `model` at p) and with the markers it used, the poses eliminated (`frame_information`; conservative, since the
    motion links the frames)."""
    at = model.with_params(p)
    qs, used = filtered_poses(at, times, markers, **options)
    rows = used.any(axis=1)
    return frame_information(at, p, qs[rows], used[rows].astype(float)), int(rows.sum())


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
) -> CalibrationResult:
    """`calibrate(model, markers, frames="all", times=times)`: every frame of a recording, consistently.

    The joint solve on `RECORDING_START_FRAMES` spread-out frames starts it (its diagnostics, frames
    and poses are the result's; its moves along the directions the data leave to the priors are
    undone), the jerk model is tuned there, then `fit_recording` maximises the filter's
    likelihood of every frame. The posterior is the per-frame information at the filtered
    poses of every frame the filter used, with the prior; the filter's covariance is that
    posterior along the directions the fit moved p in and the recording tells (the others are
    the config's conventions, held).
    """
    import time as wallclock
    from dataclasses import replace

    from ..errors import CalibrationError
    from ..sources.base import MarkerData
    from . import DEFAULT_MIN_RANGE_RAD, _base_prior_from_data, _check_markers, calibrate, calibrated_model
    from .identifiability import filter_covariance, on_conventions

    start = wallclock.perf_counter()
    markers = _check_markers(model, markers)
    times = np.asarray(times, dtype=float)
    n_start = min(RECORDING_START_FRAMES, len(markers))
    model, base_warning = _base_prior_from_data(model, markers)  # its parametrisation is the joint solve's and the fit's
    first = calibrate(model, markers, frames=n_start, robust=robust, robust_scale_m=robust_scale_m, progress=progress,
                      max_iterations=max_iterations, min_range_rad=DEFAULT_MIN_RANGE_RAD if min_range_rad is None else min_range_rad,
                      keep_conventions=False)
    if times.shape != (len(markers),) or not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0) or times[-1] <= times[0]:
        raise CalibrationError(
            f"times: give one non-decreasing time in s per frame ({len(markers)}), the recording's timestamps; "
            "or calibrate from N frames (`frames=N`)"
        )
    # the start: the joint solve's estimate in the directions the data tell; the others (conventions) stay at the input's
    told = np.clip(on_conventions(model, first.params, first.information, model.p), model.params.lower, model.params.upper)
    begin = model.with_params(told, marker_std=first.model.config.marker_std)  # the input's prior; the noise the residuals show
    head = MarkerData(times, markers, model.marker_names, (len(times) - 1) / float(times[-1] - times[0])).head(TUNE_SECONDS)
    start_psd = tuned_densities(begin, begin.p, head)
    fit = fit_recording(begin, times, markers, first.information, progress=progress, jerk_psd=start_psd,
                        retune=lambda p: tuned_densities(begin, p, head, start_psd, PSD_STEPS[1:]))  # from near: the finer sweeps
    # the posterior: the recording's information at the estimate, the prior of the input model
    work = begin.with_params(fit.params)
    information, frames_used = recording_information(work, fit.params, times, markers, jerk_psd=fit.jerk_psd)
    prm = begin.params
    free = np.flatnonzero(prm.std > 0)
    covariance = np.zeros_like(information)
    cov_free = np.linalg.inv(information[np.ix_(free, free)] + np.diag(1.0 / prm.std[free] ** 2))
    covariance[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    # the filter's: along the directions the fit moved p in (the start told them) that the recording tells; the others
    # are the config's conventions, held (a filter widened by their prior picks wrong branches)
    filter_cov = filter_covariance(begin, first.information, information)
    return replace(
        first,
        model=calibrated_model(work, fit.params, covariance, filter_cov, recording_frames=frames_used),
        params=fit.params,
        std=np.sqrt(np.maximum(np.diag(covariance), 0.0)),
        covariance=covariance,
        information=information,
        filter_covariance=filter_cov,
        recording_frames=frames_used,
        solver_s=wallclock.perf_counter() - start,
        warnings=([base_warning] if base_warning else []) + first.warnings,
    )
