"""The posterior of the joint solve on the parameters, with its flags: a parameter on a bound, one the priors decide.

Posterior covariance: (J'J)^-1 at the optimum (priors, couplings and robust weights included)
restricted to p, by the Schur complement over the poses (free poses: an active joint limit adds
nothing). The identifiability report uses the same information.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..body.parameters import Parameters
from .identifiability import Direction, prior_decided_directions
from .problem import _Problem

Array = npt.NDArray[np.float64]


def _posterior(problem: _Problem, x: Array) -> tuple[Array, Array, Array]:
    """At x: the markers' and couplings' information on p (P, P), poses eliminated (the priors excluded),
    the posterior covariance (P, P) (held parameters: 0) and each pose's variance given p (N, nv)."""
    free = problem.free
    n_params = problem.n_params
    information = np.zeros((n_params, n_params))
    information[np.ix_(free, free)], pose_var = problem.information(x)
    covariance = np.zeros((n_params, n_params))
    cov_free = np.linalg.inv(information[np.ix_(free, free)] + np.diag(problem.prior_rows**2))
    covariance[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    return information, covariance, pose_var


def _at_bound(prm: Parameters, free: npt.NDArray[np.int64], p_hat: Array) -> tuple[npt.NDArray[np.bool_], list[str]]:
    """(P,) True where a free parameter of p_hat (P,) sits on a bound (within 1e-6 of its range), and a warning for each."""
    at_bound = np.zeros(len(p_hat), dtype=bool)
    span = prm.upper[free] - prm.lower[free]
    tol = 1e-6 * np.where(np.isfinite(span), span, 1.0)
    at_bound[free] = (p_hat[free] <= prm.lower[free] + tol) | (p_hat[free] >= prm.upper[free] - tol)
    warnings = [
        f"parameter '{prm.names[k]}' ends on its bound, and its std ignores the bound; widen min/max if the bound is wrong"
        for k in np.flatnonzero(at_bound)
    ]
    return at_bound, warnings


def _prior_decided(
    model: MarkerModel, qs: Array, visible: npt.NDArray[np.bool_], information: Array
) -> tuple[tuple[Direction, ...], npt.NDArray[np.bool_]]:
    """The directions the data leave to the priors (`identifiability.prior_decided_directions`: the model set to
    the estimates, poses qs (N, nq), markers seen (N, M), information (P, P)), and (P,) True for every parameter
    that moves along one."""
    directions = tuple(prior_decided_directions(model, qs=qs, visible=visible, information=information))
    prior_decided = np.zeros(len(model.p), dtype=bool)
    for d in directions:
        for name, _ in d.parameters:
            prior_decided[model.params.index(name)] = True
    return directions, prior_decided
