"""Compiled kernels (numba) for the per-step dense algebra: explicit loops beat BLAS on tiny matrices.

One module per stage, each kernel beside the ones it calls (numba compiles a call into a kernel
imported at module level):

* `kinematics`: marker positions and Jacobians from one Pinocchio pass (`MarkerModel.kinematics`), and
  `placement_view`, the joint placements laid out as it reads them.
* `prediction`: the white-jerk transition and the covariance / state prediction.
* `update`: the gated measurement update in information form, persistent gating.
* `consider`: the filter carrying the model's parameters (`refine.ParameterEKF`): their measured
  Jacobian, the cross-covariance's prediction, the gated update on [q, qd, qdd | p].
* `limits`: joint limits on q and the velocities at a bound.
* `smoother`: one backward Rauch–Tung–Striebel step.
* `assignment`: the costs and results of labelling unlabelled points.
* `jit`: the decorator (numba's on-disk cache, in each module's __pycache__) and `compiled`.
"""

from __future__ import annotations

from .assignment import FORBIDDEN, assignment_costs, missing_age, place_points
from .consider import consider_update, measured_jacobian, predict_cross
from .jit import compiled
from .kinematics import marker_kinematics, placement_view
from .limits import advance_euclidean, enforce_limits
from .prediction import jerk_transition, predict_covariance, predict_state
from .smoother import rts_step
from .update import BLAS_MIN_NV, gated_update, persistent_gating

__all__ = [
    "BLAS_MIN_NV",
    "FORBIDDEN",
    "advance_euclidean",
    "assignment_costs",
    "compiled",
    "consider_update",
    "enforce_limits",
    "gated_update",
    "jerk_transition",
    "marker_kinematics",
    "measured_jacobian",
    "missing_age",
    "persistent_gating",
    "place_points",
    "placement_view",
    "predict_covariance",
    "predict_cross",
    "predict_state",
    "rts_step",
]
