"""The joint solve: short passes of scipy's 'trf' in the whitened variables, robust weights, refits from random starts.

Each pass starts by refining every pose alone with p held (batched Levenberg-Marquardt: the poses
carry most of the nonlinearity) and rebuilds the variables there, so the solve converges in a few
dozen evaluations whatever N. Once during the solve and once at its end, every frame is also
refitted from random starts: a noisy frame can fit nearly as well in a wrong local pose, and such
frames bias p.

Robust loss (`huber`, `soft_l1`, `cauchy`) by iteratively reweighted least squares: scipy's `loss=` would
also bend the prior residuals, so instead each marker observation k gets the weight
w_k = ρ'(s_k) (s_k = |r_k|² / c², r_k its 3-vector residual [m], c = `robust_scale_m`),
recomputed after every pass until the weights settle. At that fixed point the gradient is the
robust cost's; the priors are never reweighted.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse
from scipy.optimize import least_squares

from .identifiability import told_part
from .poses import SEED_ITERATIONS, Progress, farthest_point_sampling, pose_features
from .problem import _Preconditioned, _Problem

Array = npt.NDArray[np.float64]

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


def _pass(
    problem: _Problem, x: Array, tolerance: float, progress: Progress | None, used: int, budget: int
) -> tuple[Array, int, int]:
    """One pass from x: every pose refined alone with the parameters held, the whitened variables rebuilt there,
    up to `_PASS_EVALUATIONS` trf steps (`budget - used` at most).

    Returns:
        x with poses past a limit moved onto it, scipy's status, Jacobian evaluations trf made.
    """
    all_frames = np.arange(problem.n_frames)
    refined, _ = problem.fit_poses(x, all_frames, problem.poses(x), _REFINE_ITERATIONS)
    x = problem.reseed(x, all_frames, refined)
    pre = _Preconditioned(problem, x)
    lower, upper = pre.bounds()
    count = [0]

    def jacobian(z: Array) -> scipy.sparse.csr_matrix:
        count[0] += 1
        if progress is not None:
            progress("solving", min(used + count[0], budget), budget)
        return pre.jacobian(z)

    solution = least_squares(
        pre.residuals, np.clip(pre.z0(), lower, upper), jac=jacobian, bounds=(lower, upper), method="trf",
        x_scale=pre.x_scale(), tr_solver="lsmr", ftol=tolerance, xtol=_XTOL, gtol=_GTOL,
        max_nfev=min(_PASS_EVALUATIONS, budget - used),
    )
    return problem.project(pre.x(solution.x)), int(solution.status), count[0]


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

    Each pass (`_pass`): every pose is refined alone with the parameters held, the whitened variables are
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
    tolerance = _COST_TOLERANCE / max(1.0, 0.5 * problem.n_rows)  # relative: about that absolute change
    scale_m = scale_m[problem.marker_of]
    x = problem.x0() if x is None else x
    used, passes, final_refit = 0, 0, False
    while used < budget:
        if passes == _REFIT_PASS and early_refit:
            x, _ = _refit_poses(problem, x, rng)
        x, status, evaluations = _pass(problem, x, tolerance, progress, used, budget)
        used += evaluations + 1  # + the Jacobian the variables were built from
        passes += 1
        settled = True
        if robust:
            new = _robust_weights(robust, problem.marker_residuals(x), scale_m)
            settled = bool(np.max(np.abs(new - problem.weights)) < _WEIGHT_TOLERANCE)
            problem.weights = new
        if settled and status > 0 and evaluations <= _SETTLED_EVALUATIONS:
            if final_refit:
                return x, used, True
            final_refit = True
            x, changed = _refit_poses(problem, x, rng)
            if not changed:
                return x, used, True
    return x, used, False


def _solve_warm_started(
    problem: _Problem, seeds: Array, robust: str | None, scale_m: Array, progress: Progress | None, budget: int
) -> tuple[Array, int, bool]:
    """`_solve` of every frame; above `_WARM_START_FRAMES` frames, a spread-out subset of that size is solved first
    and every frame starts from its parameters, its pose refitted from its seed (seeds (N, nq)).

    Returns:
        x (N nv + n_free,), Jacobian evaluations used (subset included), converged.
    """
    x, early_refit, iterations = None, True, 0
    if problem.n_frames > _WARM_START_FRAMES:
        work, free = problem.model, problem.free
        subset = farthest_point_sampling(pose_features(work, seeds), _WARM_START_FRAMES)
        sub = _Problem(work, problem.markers[subset], seeds[subset], free)
        x_sub, iterations, _ = _solve(sub, robust, scale_m, progress, budget)
        x = problem.x0()
        x[problem.n_v :] = x_sub[sub.n_v :]
        every = np.arange(problem.n_frames)
        x = problem.reseed(x, every, problem.fit_poses(x, every, seeds, SEED_ITERATIONS)[0])
        early_refit = False
    x, used, converged = _solve(problem, robust, scale_m, progress, budget - iterations, x, early_refit)
    return x, iterations + used, converged


def _keep_conventions(problem: _Problem, x: Array, initial: Array) -> Array:
    """x with the parameters' move from `initial` (P,) along the directions the data leave to the priors undone, poses refitted.

    Those directions are conventions (where the zero pose puts a lone marker, the base about an
    axis nothing sees: `identifiability.told_part`); the solve drifts along them through the
    nonlinearity, which turns the tracked angles' zeros away from the config's (a 20-frame
    solve of the index finger: mcp_abd 3-5x the true model's error even once refined on a
    recording). The parameters are clipped to their bounds. The move is undone linearly here: a far
    turn undone as a turn (`identifiability.on_conventions`, the whole-recording start's) tracked the
    real glove's thumb tip at 17 mm RMS after a 50-frame calibration (`tests/test_hand.py`: ≤ 8 mm).
    """
    work, free = problem.model, problem.free
    information = np.zeros((len(initial), len(initial)))
    information[np.ix_(free, free)] = problem.information(x)[0]
    told = initial + told_part(work, problem.params(x) - initial, information=information)
    x = x.copy()
    x[problem.n_v :] = np.clip(told, work.params.lower, work.params.upper)[free]
    every = np.arange(problem.n_frames)
    return problem.reseed(x, every, problem.fit_poses(x, every, problem.poses(x), SEED_ITERATIONS)[0])
