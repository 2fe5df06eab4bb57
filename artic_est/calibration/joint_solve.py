"""`calibrate`: the joint solve of the parameters and every frame's pose, step by step.

Check the input, re-centre a far base prior, choose the frames and seed their poses, build the
MAP problem, solve it (warm-started on a subset when there are many frames), undo the drift along
what the data leave to the priors, then the posterior and the diagnostics.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import CalibrationError
from .base_prior import _base_prior_from_data
from .diagnostics import _joint_diagnostics, _marker_noise, _marker_rms, _noise_ratio
from .identifiability import identifiable_covariance
from .inputs import _check_markers, _frame_indices
from .poses import Progress
from .posterior import _at_bound, _posterior, _prior_decided
from .problem import _Problem
from .result import CalibrationResult, calibrated_model
from .solve import ROBUST_LOSSES, _keep_conventions, _robust_cost, _solve_warm_started

Array = npt.NDArray[np.float64]

DEFAULT_MIN_RANGE_RAD = np.radians(10.0)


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
    keep_conventions: bool = True,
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
            whole-recording calibration (`calibration.recording`): the joint solve on
            `RECORDING_START_FRAMES` spread-out frames, then the parameters that maximise the
            tracking filter's likelihood of every frame — consistent where the joint solve keeps
            a bias of order σ².
        keep_conventions: Undo the solve's move along the directions the data leave to the
            priors (the config's conventions, `solve._keep_conventions`; the poses refitted).
            False: the plain MAP (the whole-recording calibration projects its start itself).

    Returns:
        The calibrated model, estimates, posterior stds and diagnostics.

    Raises:
        CalibrationError: bad input, in one line (shape, inf, no data, too few observations).
    """
    if isinstance(frames, str) and frames == "all" and times is not None:
        from .recording import calibrate_recording  # it builds on this function

        return calibrate_recording(model, markers, times, robust, robust_scale_m, progress, max_iterations, min_range_rad)
    start = time.perf_counter()
    _check_robust(robust, robust_scale_m)
    markers = _check_markers(model, markers)
    work, base_warning = _base_prior_from_data(model, markers)  # a private copy: the caller's model never changes
    initial = work.p.copy()  # before the solve sets the estimates on `work`
    indices, seeds = _frame_indices(work, markers, frames, progress)
    problem = _problem(work, markers, indices, seeds)
    scale_m = 3.0 * work.marker_std if robust_scale_m is None else np.full(work.n_markers, float(robust_scale_m))
    x, iterations, converged = _solve_warm_started(problem, seeds, robust, scale_m, progress, max_iterations)
    if keep_conventions:
        x = _keep_conventions(problem, x, initial)
    warnings: list[str] = [base_warning] if base_warning else []
    if not converged:
        warnings.append(
            f"the solver stopped after {max_iterations} evaluations before converging"
            + (" (the robust weights kept moving)" if robust else "")
            + "; the estimate may be off: raise max_iterations"
        )
    return _result(problem, x, indices, initial, robust, scale_m, iterations, min_range_rad, warnings, start)


def _check_robust(robust: str | None, robust_scale_m: float | None) -> None:
    """CalibrationError unless `robust` is None or one of `ROBUST_LOSSES` and `robust_scale_m` None or positive."""
    if robust is not None and robust not in ROBUST_LOSSES:
        raise CalibrationError(f"robust: '{robust}' is not a robust loss; valid: {list(ROBUST_LOSSES)} or None")
    if robust_scale_m is not None and not robust_scale_m > 0:
        raise CalibrationError(f"robust_scale_m: {robust_scale_m!r} is not a positive length in m; give e.g. 0.01")


def _problem(work: MarkerModel, markers: Array, indices: npt.NDArray[np.int64], seeds: Array) -> _Problem:
    """The MAP problem over the frames `indices` of markers (T, M, 3) [m] from their seeds (N, nq), every
    parameter with a positive prior std free; CalibrationError when it has fewer marker coordinates than unknowns."""
    free = np.flatnonzero(work.params.std > 0)
    problem = _Problem(work, markers[indices], seeds, free)
    if 3 * problem.n_obs < problem.n_x:
        raise CalibrationError(
            f"markers: {len(indices)} usable frame(s) give {3 * problem.n_obs} marker coordinates for {problem.n_x} unknowns "
            f"({len(free)} parameters + {work.nv} per frame); give more frames, with more markers seen"
        )
    return problem


def _result(
    problem: _Problem, x: Array, indices: npt.NDArray[np.int64], initial: Array, robust: str | None, scale_m: Array,
    iterations: int, min_range_rad: float, warnings: list[str], start: float,
) -> CalibrationResult:
    """The result at the solution x: estimates, posterior, diagnostics. The diagnostics' warnings come first,
    then `warnings` (the base prior's, the solver's), the bounds hit and the markers never seen.

    Args:
        scale_m: The robust loss's scale per marker (M,) [m].
        start: `time.perf_counter()` when the calibration started [s].
    """
    work = problem.model
    p_hat = problem.params(x)
    qs = problem.poses(x)
    residuals = problem.marker_residuals(x)
    pseudo = 0.5 * float(np.sum(problem.coupling_residuals(x) ** 2) + np.sum(problem.prior_residuals(x) ** 2))
    cost = _robust_cost(robust, residuals, problem.inv_sigma, scale_m[problem.marker_of]) + pseudo
    information, covariance, pose_var = _posterior(problem, x)
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    at_bound, bound_warnings = _at_bound(work.params, problem.free, p_hat)
    work.set_params(p_hat)
    directions, prior_decided = _prior_decided(work, qs, problem.visible, information)
    noise_ratio = _noise_ratio(problem, residuals, pseudo)
    motion, undetermined, diagnostics = _joint_diagnostics(work, qs, pose_var, noise_ratio, min_range_rad)
    rms, unseen_warnings = _marker_rms(problem, residuals)
    warnings = diagnostics + warnings + bound_warnings + unseen_warnings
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
