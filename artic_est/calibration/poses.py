"""Per-frame poses for calibration, many at once: batched IK, the couplings' prior rows, frame selection.

A pose fit holds the model's parameters and fits each frame's configuration alone: the cost is
1/2 Σ_seen m (w_m |h_m(q) - y_m|)² (w = sqrt(robust weight) / σ_m) plus the couplings'
1/2 Σ_c ((q[joint_c] - ratio_c q[follows_c]) / std_c)², the same rows the joint calibration puts
on every frame's pose, so poses fitted here and poses fitted jointly with the parameters see one
cost.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from ..body.ik import align_base
from ..body.model import MarkerModel
from ..errors import CalibrationError
from ..tracking.ekf import coupling_rows

Array = npt.NDArray[np.float64]
Progress = Callable[[str, int, int], None]
"""progress(stage, done, total): called while calibrating ('seeding poses', 'solving')."""

DEFAULT_FRAMES = 20
MAX_CANDIDATES = 2000  # frames of a long recording looked at (evenly spaced) when choosing N
SEED_ITERATIONS = 30  # Levenberg-Marquardt iterations of the IK seeding every frame
SELECT_ITERATIONS = 10  # of those, the ones every candidate frame gets before frame selection (enough to place its markers)
_FIT_TOLERANCE = 1e-6  # a pose whose nearly Gauss-Newton step gains less [1/2 chi-square] has converged


class Couplings:
    """The config's soft couplings as whitened prior rows on each pose: r_c = (q[joint] - ratio q[follows]) / std.

    Attributes:
        jacobian: d r / d v (n_c, nv) [1/rad] (or [1/m]), the same at every configuration (the
            coupled joints are one-coordinate joints, whose tangent is the coordinate).
    """

    def __init__(self, model: MarkerModel) -> None:
        rows, variance = coupling_rows(model)  # (n_c, nv), (n_c,)
        self.jacobian: Array = rows / np.sqrt(variance)[:, None]
        columns = np.flatnonzero(self.jacobian.any(axis=0))
        table = model.joint_table
        row_of = {int(v): n for n, v in enumerate(table.v_index)}  # tangent index -> joint row
        joint_rows = np.array([row_of[int(k)] for k in columns], dtype=np.int64)
        self._columns = self.jacobian[:, columns]  # (n_c, n_j)
        self._q_index = table.q_index[joint_rows]
        self._continuous = table.continuous[joint_rows]

    def __len__(self) -> int:
        return len(self.jacobian)

    def residuals(self, qs: Array) -> Array:
        """Whitened coupling residuals (N, n_c) of configurations qs (N, nq)."""
        values = qs[:, self._q_index]  # (N, n_j): q ⊖ zero of each coupled joint
        if self._continuous.any():  # (cos, sin) -> angle
            k = self._q_index[self._continuous]
            values[:, self._continuous] = np.arctan2(qs[:, k + 1], qs[:, k])
        return values @ self._columns.T


def integrate_poses(model: MarkerModel, qs: Array, vs: Array) -> Array:
    """q ⊕ v for N configurations (N, nq) and tangents (N, nv): a sum when every joint is a vector space."""
    if model.nq == model.nv:
        return qs + vs
    return np.array([model.integrate(q, v) for q, v in zip(qs, vs)])


def limited_joints(model: MarkerModel) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Configuration and tangent indices (L,) of the joints with finite limits (1-dof joints), in Pinocchio's tree order."""
    table = model.joint_table
    keep = (table.nq == 1) & np.isfinite(table.lower)
    order = np.argsort(table.q_index[keep])
    return table.q_index[keep][order], table.v_index[keep][order]


def marker_positions(model: MarkerModel, qs: Array) -> Array:
    """Marker positions (N, M, 3) [m] at configurations qs (N, nq), current parameters."""
    out = np.empty((len(qs), model.n_markers, 3))
    for i, q in enumerate(qs):
        out[i] = model.kinematics(q)[0]
    return out


def fit_poses(
    model: MarkerModel, couplings: Couplings, targets: Array, weight: Array, q0: Array, iterations: int
) -> tuple[Array, Array]:
    """Levenberg-Marquardt on B poses at once, the model's current parameters, limits respected.

    The batched twin of `ik.solve_ik` (same damped Gauss-Newton on the noise-weighted residual,
    clipped to the joint limits), vectorised over the poses, with the couplings' prior rows. A
    coordinate on a limit that the descent pushes outwards is held for that step (projected
    Gauss-Newton); the damping follows the gain ratio (Nielsen). A pose stops once a step the
    model predicted well gains less than `_FIT_TOLERANCE`, or it cannot move; the others go on.

    Args:
        couplings: `Couplings(model)`.
        targets: Marker frames (B, M, 3) [m], NaN = missing.
        weight: sqrt(weight) / σ per marker (B, M) [1/m], 0 where not to count.
        q0: Starting configurations (B, nq).
        iterations: Most iterations (each evaluates every pose still moving once).

    Returns:
        The fitted configurations (B, nq) and their costs (B,) (markers and couplings, 1/2 Σ r²).
    """
    limit_q, limit_v = limited_joints(model)
    lo, hi = model.lower[limit_q], model.upper[limit_q]
    targets = np.nan_to_num(targets)
    w = weight[:, :, None]  # (B, M, 1)
    m, nv = model.n_markers, model.nv
    c = couplings.jacobian  # (n_c, nv), constant
    c_normal = c.T @ c  # (nv, nv)

    def evaluate(rows: npt.NDArray[np.int64], qs: Array) -> tuple[Array, Array, Array, Array]:
        """Weighted residuals (b, 3M), coupling residuals (b, n_c), Jacobian (b, 3M, nv), costs (b,) of poses `rows`."""
        positions = np.empty((len(rows), m, 3))
        jac = np.empty((len(rows), m, 3, nv))
        for b, q in enumerate(qs):
            positions[b], jac[b] = model.kinematics(q)
        wr = w[rows]
        r = ((positions - targets[rows]) * wr).reshape(len(rows), 3 * m)
        r_c = couplings.residuals(qs)
        return r, r_c, (jac * wr[..., None]).reshape(len(rows), 3 * m, nv), 0.5 * (np.sum(r**2, axis=1) + np.sum(r_c**2, axis=1))

    q = q0.copy()
    q[:, limit_q] = np.clip(q[:, limit_q], lo, hi)
    r, r_c, jac, cost = evaluate(np.arange(len(q)), q)
    damping = np.full(len(q), 1e-3)
    growth = np.full(len(q), 2.0)  # the damping's factor at the next rejected step
    eye = np.eye(nv)
    active = np.arange(len(q))  # poses still moving
    for _ in range(iterations):
        if active.size == 0:
            break
        jac_t = jac[active].transpose(0, 2, 1)
        hessian = jac_t @ jac[active] + c_normal  # (b, nv, nv)
        gradient = (jac_t @ r[active][:, :, None])[:, :, 0] + r_c[active] @ c
        # a coordinate on a limit that descent pushes outwards is held: the others' step must not count on it
        at = q[active][:, limit_q]
        held = np.zeros(gradient.shape, dtype=bool)
        held[:, limit_v] = ((at <= lo) & (gradient[:, limit_v] > 0)) | ((at >= hi) & (gradient[:, limit_v] < 0))
        free = ~held
        gradient *= free
        hessian = hessian * (free[:, :, None] & free[:, None, :]) + held[:, :, None] * eye
        diagonal = np.diagonal(hessian, axis1=1, axis2=2)
        damped = hessian + damping[active, None, None] * diagonal[:, :, None] * eye + 1e-9 * eye  # the ridge: a coordinate nothing sees
        step = -np.linalg.solve(damped, gradient[:, :, None])[:, :, 0]
        predicted = -np.sum(step * (gradient + 0.5 * (hessian @ step[:, :, None])[:, :, 0]), axis=1)  # the model's decrease
        trial = integrate_poses(model, q[active], step)  # type: ignore[arg-type]  # numpy types solve()'s result floating[Any]
        trial[:, limit_q] = np.clip(trial[:, limit_q], lo, hi)
        r_t, r_c_t, jac_new, cost_t = evaluate(active, trial)
        gain = cost[active] - cost_t
        better = gain > 0
        ratio = gain / np.maximum(predicted, 1e-300)
        done = (better & (gain < _FIT_TOLERANCE) & (ratio > 0.25)) | np.all(trial == q[active], axis=1)
        take = active[better]
        q[take], r[take], r_c[take], jac[take], cost[take] = trial[better], r_t[better], r_c_t[better], jac_new[better], cost_t[better]
        # Nielsen: after a success down by the gain ratio, after failures up ever faster
        d, g = damping[active], growth[active]
        damping[active] = np.where(better, d * np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.clip(ratio, 0.0, 1.0) - 1.0) ** 3), d * g)
        growth[active] = np.where(better, 2.0, 2.0 * g)
        active = active[~done]
    return q, cost


def seed_poses(model: MarkerModel, frames: Array, iterations: int = SEED_ITERATIONS, q0: Array | None = None) -> Array:
    """IK pose (K, nq) of each frame (K, M, 3) [m] on the model's current parameters, couplings included.

    From q0 (K, nq), by default the zero pose (a floating base first aligned by Kabsch), as
    `ik.solve_ik`, batched.
    """
    if q0 is None:
        q0 = np.tile(model.neutral(), (len(frames), 1))
        if model.floating:
            q0 = np.array([align_base(model, frame, q) for frame, q in zip(frames, q0)])
    weight = np.where(np.isnan(frames).any(axis=2), 0.0, 1.0 / model.marker_std)
    return fit_poses(model, Couplings(model), frames, weight, q0, iterations)[0]


# frame selection --------------------------------------------------------------------------------


def min_visible_markers(model: MarkerModel) -> int:
    """Markers a frame needs to be chosen: more coordinates than its pose has unknowns (3 for a floating base)."""
    return max(model.nv // 3 + 1, 3 if model.floating else 1)


def pose_features(model: MarkerModel, qs: Array) -> Array:
    """Model marker positions (K, 3M) [m] at poses qs, a floating base put at its prior: where the pose puts the markers."""
    if model.floating:
        qs = qs.copy()
        qs[:, :7] = model.neutral()[:7]
    return marker_positions(model, qs).reshape(len(qs), -1)


def farthest_point_sampling(features: Array, n: int) -> npt.NDArray[np.int64]:
    """n row indices (sorted) of features (K, D) spread out: start farthest from the mean, then greedily farthest."""
    chosen = [int(np.argmax(np.linalg.norm(features - features.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(features - features[chosen[0]], axis=1)
    for _ in range(min(n, len(features)) - 1):
        k = int(np.argmax(distance))
        chosen.append(k)
        distance = np.minimum(distance, np.linalg.norm(features - features[k], axis=1))
    return np.array(sorted(chosen), dtype=np.int64)


def select_frames(
    model: MarkerModel, markers: Array, n: int = DEFAULT_FRAMES, progress: Progress | None = None
) -> tuple[npt.NDArray[np.int64], Array]:
    """n frames of a recording (T, M, 3) that span its range of motion, and their IK poses (n, nq).

    Candidates: the frames seeing the most markers (the largest count k >= `min_visible_markers`
    that at least n frames reach; at most MAX_CANDIDATES of them, evenly spaced). Each is solved
    by a short IK (`SELECT_ITERATIONS`) and described by where its pose puts the markers;
    farthest-point sampling in that space picks n, whose IK then goes on to `SEED_ITERATIONS`.
    """
    n_visible = (~np.isnan(markers).any(axis=2)).sum(axis=1)  # (T,)
    threshold = min_visible_markers(model)
    for k in range(model.n_markers, threshold - 1, -1):
        if np.count_nonzero(n_visible >= k) >= n:
            threshold = k
            break
    candidates = np.flatnonzero(n_visible >= threshold)
    if candidates.size == 0:
        raise CalibrationError(
            f"markers: no frame sees {threshold} or more of the {model.n_markers} markers, which a frame needs to tell its pose; "
            "record with fewer occlusions"
        )
    if candidates.size > MAX_CANDIDATES:
        candidates = candidates[np.unique(np.linspace(0, candidates.size - 1, MAX_CANDIDATES).round().astype(np.int64))]
    if progress is not None:
        progress("seeding poses", 0, 1)
    if candidates.size <= n:
        picked, qs = np.arange(candidates.size), seed_poses(model, markers[candidates])
    else:
        qs = seed_poses(model, markers[candidates], SELECT_ITERATIONS)
        picked = farthest_point_sampling(pose_features(model, qs), n)
        qs = seed_poses(model, markers[candidates[picked]], SEED_ITERATIONS - SELECT_ITERATIONS, qs[picked])
    if progress is not None:
        progress("seeding poses", 1, 1)
    return candidates[picked], qs


__all__ = [
    "DEFAULT_FRAMES",
    "Couplings",
    "farthest_point_sampling",
    "fit_poses",
    "integrate_poses",
    "limited_joints",
    "marker_positions",
    "min_visible_markers",
    "pose_features",
    "seed_poses",
    "select_frames",
]
