"""Unlabelled points labelled without a prediction (a track's start), and the minimum-cost matching both labellers use.

When the track (re)starts there is no prediction. Without a hint (`--unlabelled`), the labelling
comes from IK over candidate assignments: from a set of start poses (the last estimate, the
neutral pose, the middle of the joint ranges and random poses inside the limits; for a floating
base each in a set of orientations, centred on the points), points and model markers are matched
by distance, the pose fitted to that matching by IK, and the two repeated until the matching
holds (iterative closest points over the kinematics); the labelling with the most markers matched
within the noise, then the smallest RMS, wins. The running labeller (`assignment.LabellingFilter`)
calls it at a start and refits with `fit_labels` when a marker stays unmatched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from ..body.ik import rigid_alignment, solve_ik
from ..body.model import MarkerModel
from ..kernels import FORBIDDEN, place_points

Array = npt.NDArray[np.float64]
RANDOM_STARTS = 16
"""Random poses tried (besides the neutral and mid-range ones) when a track starts without labels."""
ORIENTATIONS = 24
"""Orientations of a floating base tried per start pose (the cube's rotations)."""
ICP_ROUNDS = 8
"""Match-then-fit rounds per start pose at most."""
MATCH_SIGMAS = 5.0
"""A point within this many marker stds of a model marker counts as matched at the start."""
BRANCH_SAMPLES = 48
"""Random poses tried per branch (a finger) at a start."""
CONFIDENT_RMS_SIGMAS = 2.2
"""A start labelling is confident when its RMS is within this many marker stds (a 3-D residual's RMS is ~1.7 σ) ..."""
STRAYS_ALLOWED = 2
"""... and every point but this many (stray reflections; at most a fifth of the markers) is matched."""
ROOT_PLACEMENTS = 64
"""Root placements (point triples fitting the root's triangle) looked at most, best triangle fit first ..."""
ROOT_CANDIDATES = 4
"""... and the root poses searched further, those whose branches fit best first."""


def match_points(costs: Array, points: Array) -> tuple[Array, npt.NDArray[np.int64], int]:
    """The minimum-cost labelling of points (K, 3) [m] over an (M, K + M) cost matrix (`kernels.assignment_costs`).

    Returns:
        (frame (M, 3) [m] in model order, NaN = missing; point index per marker (M,), -1 =
        missing; markers given a point).
    """
    rows, cols = linear_sum_assignment(costs)
    frame = np.empty((costs.shape[0], 3))
    marker_point = np.empty(costs.shape[0], dtype=np.int64)
    n = place_points(points, rows, cols, costs, frame, marker_point)
    return frame, marker_point, n


def frame_from(points: Array, marker_point: npt.NDArray[np.int64]) -> Array:
    """The (M, 3) frame in model order: marker i at points[marker_point[i]], NaN where it is -1."""
    frame = np.full((len(marker_point), 3), np.nan)
    seen = marker_point >= 0
    frame[seen] = points[marker_point[seen]]
    return frame


def _nearest_matching(predicted: Array, points: Array, radius: float) -> npt.NDArray[np.int64]:
    """Point per marker (M,) minimising the summed squared distances, a marker farther than radius [m] missing (-1)."""
    m, k = len(predicted), len(points)
    d2 = np.sum((predicted[:, None, :] - points[None, :, :]) ** 2, axis=2)
    limit = radius * radius
    costs = np.full((m, k + m), FORBIDDEN)
    costs[:, :k] = np.where(d2 <= limit, d2, FORBIDDEN)
    costs[np.arange(m), k + np.arange(m)] = limit
    return match_points(costs, points)[1]


def _root_placements(model: MarkerModel, points: Array, tolerance: float) -> list[Array]:
    """Root poses (7,) putting the root body's markers on points, best first: every point triple whose distances match
    the root's widest marker triangle to `tolerance` [m], aligned by Kabsch, ranked by the triangle's misfit; those
    that place every root marker, at most `ROOT_PLACEMENTS`."""
    root = np.flatnonzero(model.root_markers)
    neutral = model.neutral()
    reference = model.positions(neutral)[root]
    d_ref = np.linalg.norm(reference[:, None] - reference[None], axis=2)
    triangles = [(a, b, c) for a in range(len(root)) for b in range(a + 1, len(root)) for c in range(b + 1, len(root))]
    a, b, c = max(triangles, key=lambda abc: min(d_ref[abc[0], abc[1]], d_ref[abc[1], abc[2]], d_ref[abc[0], abc[2]]))
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    ranked: list[tuple[float, Array]] = []
    for i, j in zip(*np.nonzero(np.abs(d - d_ref[a, b]) < tolerance)):
        for k in np.flatnonzero((np.abs(d[j] - d_ref[b, c]) < tolerance) & (np.abs(d[i] - d_ref[a, c]) < tolerance)):
            motion = rigid_alignment(reference[[a, b, c]], points[[i, j, k]])
            placed = reference @ motion.rotation.T + motion.translation
            nearest = np.min(np.linalg.norm(placed[:, None] - points[None], axis=2), axis=1)
            if np.all(nearest < tolerance):
                misfit = abs(d[i, j] - d_ref[a, b]) + abs(d[j, k] - d_ref[b, c]) + abs(d[i, k] - d_ref[a, c]) + float(nearest.sum())
                ranked.append((misfit, pin.SE3ToXYZQUAT(motion * pin.XYZQUATToSE3(neutral[:7]))))
    ranked.sort(key=lambda r: r[0])
    return [pose for _, pose in ranked[:ROOT_PLACEMENTS]]


def _bases(model: MarkerModel, points: Array, tolerance: float, last_try: bool) -> tuple[list[Array], bool] | None:
    """(Root poses (7,) to start from, whether the root markers placed them); ([], True) for a fixed base.

    Those the root markers allow (`_root_placements`) when the root has 3 or more; else, or on the
    last try when they are not all seen, the neutral pose turned through the cube's rotations and
    centred on the points. None: the root's markers are not all seen in this frame (try another).
    """
    if not model.floating:
        return [], True
    if np.count_nonzero(model.root_markers) >= 3 and len(points) >= 3:
        roots = _root_placements(model, points, tolerance)
        if roots:
            return roots, True
        if not last_try:
            return None
    centre, neutral = points.mean(axis=0), model.neutral()
    bases = []
    for rot in Rotation.create_group("O").as_matrix()[:ORIENTATIONS]:
        posed = neutral.copy()
        placement = pin.XYZQUATToSE3(neutral[:7])
        placement.rotation = rot @ placement.rotation
        posed[:7] = pin.SE3ToXYZQUAT(placement)
        posed[:3] += centre - model.positions(posed).mean(axis=0)
        bases.append(posed[:7])
    return bases, False


def fit_labels(
    model: MarkerModel, points: Array, q0: Array, tight: float, radius: float | None = None
) -> tuple[tuple[int, float], npt.NDArray[np.int64], Array]:
    """Iterative closest points over the kinematics from q0, the matching radius halved from `radius` [m] (default half
    the body's size) to `tight` [m]: ((markers matched within `tight`, -RMS [m]), matching, q)."""
    q, matching, radius = q0, None, 0.5 * model.size_m if radius is None else radius
    for _ in range(ICP_ROUNDS):
        new = _nearest_matching(model.positions(q), points, max(radius, tight))
        if (matching is not None and np.array_equal(new, matching) and radius <= tight) or not np.any(new >= 0):
            break
        matching = new
        q = solve_ik(model, frame_from(points, matching), q0=q, iterations=10).q
        radius *= 0.5
    predicted = model.positions(q)
    matching = _nearest_matching(predicted, points, tight)
    seen = matching >= 0
    rms = float(np.sqrt(np.mean(np.sum((predicted[seen] - points[matching[seen]]) ** 2, axis=1)))) if seen.any() else np.inf
    return (int(seen.sum()), -rms), matching, q


def _branch_poses(model: MarkerModel, points: Array, q0: Array, rng: np.random.Generator, radius: float) -> tuple[Array, float]:
    """q0 with each branch's joints set to the best of `BRANCH_SAMPLES` random poses for that branch alone (its markers
    matched to the nearest points), and the summed cost [m²] (a marker farther than radius [m] costs radius²): the
    branches of a hand searched one by one instead of all together."""
    q, total = q0.copy(), 0.0
    for markers, q_index in model.branches:
        best, best_cost = q0[q_index], np.inf
        for k in range(BRANCH_SAMPLES):
            trial = q.copy()
            trial[q_index] = model.random_configuration(rng, margin=0.05)[q_index] if k else q0[q_index]
            predicted = model.positions(trial)[markers]
            matching = _nearest_matching(predicted, points, radius)
            seen = matching >= 0
            cost = float(np.sum((predicted[seen] - points[matching[seen]]) ** 2) + radius**2 * np.count_nonzero(~seen))
            if cost < best_cost:
                best, best_cost = trial[q_index], cost
        q[q_index] = best
        total += best_cost
    return q, total


@dataclass(frozen=True)
class Labelling:
    """A labelling found without a prediction (`search_assignment`).

    Attributes:
        marker_point: Point index per marker (M,), -1 = missing.
        matched: Markers given a point within `MATCH_SIGMAS` marker stds.
        rms_m: RMS distance of those markers to their points at the fitted pose [m].
        confident: The fit is at the noise level with every point but `STRAYS_ALLOWED` matched.
    """

    marker_point: npt.NDArray[np.int64]
    matched: int
    rms_m: float
    confident: bool


def search_assignment(model: MarkerModel, points: Array, last: Array | None = None, seed: int = 0, last_try: bool = True) -> Labelling:
    """The labelling of a frame with no prediction: IK over candidate assignments.

    Tried: the last estimate; at the candidate root poses (`_bases`) whose branches fit best
    (`_branch_poses`), those branch poses and the neutral and mid-range joint poses; then, unless
    one of these is confident (`Labelling.confident`), random joint poses at the two best root
    poses. A labelling of every point at the noise level ends the search early. The labelling with
    the most markers within `MATCH_SIGMAS` marker stds, then the smallest RMS, wins.

    Args:
        model: The marker model.
        points: The frame's points (K, 3) [m], unlabelled.
        last: The last estimate's configuration (nq,), tried first.
        seed: Seed of the random start poses.
        last_try: False: when the root's markers are not all seen, give up at once (not confident)
            rather than search blind, so that a later frame is tried.
    """
    if len(points) == 0:
        return Labelling(np.full(model.n_markers, -1, dtype=np.int64), 0, np.inf, False)
    sigma = float(np.max(model.marker_std))
    tight = MATCH_SIGMAS * sigma
    needed = max(3, min(model.n_markers, len(points)) - min(STRAYS_ALLOWED, model.n_markers // 5))
    neutral = model.neutral()
    mid = neutral.copy()
    bounded = np.isfinite(model.lower) & np.isfinite(model.upper)
    mid[bounded] = 0.5 * (model.lower[bounded] + model.upper[bounded])
    rng = np.random.default_rng(seed)
    tried: list[tuple[tuple[int, float], npt.NDArray[np.int64], Array]] = []

    def confident(score: tuple[int, float]) -> bool:
        return score[0] >= needed and -score[1] <= CONFIDENT_RMS_SIGMAS * sigma

    found = _bases(model, points, tight, last_try)
    if found is None and last is None:
        return Labelling(np.full(model.n_markers, -1, dtype=np.int64), 0, np.inf, False)
    bases, by_root = found if found is not None else ([], True)

    # every candidate root pose, its branches posed one by one: the root poses whose branches fit best come first
    posed = [_branch_poses(model, points, np.concatenate([base, mid[7:]]) if model.floating else mid, rng, 3 * tight)
             for base in bases or [neutral[:7]]]  # fmt: skip
    posed.sort(key=lambda r: r[1])

    structured = ([last] if last is not None else []) + [
        q for q_branches, _ in posed[: ROOT_CANDIDATES if by_root else len(posed)]
        for q in (q_branches, *(np.concatenate([q_branches[:7], j[7:]]) if model.floating else j for j in (neutral, mid)))
    ]  # fmt: skip
    complete = (min(model.n_markers, len(points)), -CONFIDENT_RMS_SIGMAS * sigma)
    for q0 in structured:  # the structured starts all tried, unless one labels every point at the noise level
        tried.append(fit_labels(model, points, q0, tight))
        if tried[-1][0] >= complete:
            break
    if not confident(max(tried, key=lambda r: r[0])[0]):
        best_bases = sorted(tried, key=lambda r: r[0], reverse=True)[:2]
        for _ in range(RANDOM_STARTS):
            joints = model.random_configuration(rng, margin=0.1)
            for q in ([np.concatenate([b[:7], joints[7:]]) for _, _, b in best_bases] if model.floating else [joints]):
                tried.append(fit_labels(model, points, q, tight))
            if max(tried, key=lambda r: r[0])[0] >= complete:
                break
    score, marker_point, _ = max(tried, key=lambda r: r[0])
    return Labelling(marker_point, score[0], -score[1], confident(score))
