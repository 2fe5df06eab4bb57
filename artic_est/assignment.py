"""Unlabelled markers labelled by the filter: each frame's points matched to the predicted markers.

A source may give points without labels (`--unlabelled`: any order, any count, stray reflections
included) or labels that cannot be trusted (`--relabel`: labels are a hint). While the track
runs, points are assigned to markers by minimum-cost assignment
(`scipy.optimize.linear_sum_assignment`) on the squared Mahalanobis distance to each marker's
prediction, r' (J P Jᵀ + σ² I)⁻¹ r, with a "missing" choice per marker at the filter's own gate:
a marker takes a point only if it is inside the gate and no cheaper labelling of the frame
exists, so a label swap becomes a re-match and a stray point is left out.

When the track (re)starts there is no prediction. With a hint (`--relabel`) the frame is taken
as labelled; without one, the labelling comes from IK over candidate assignments: from a set of
start poses (the last estimate, the neutral pose, the middle of the joint ranges and random
poses inside the limits; for a floating base each in a set of orientations, centred on the
points), points and model markers are matched by distance, the pose fitted to that matching by
IK, and the two repeated until the matching holds (iterative closest points over the
kinematics); the labelling with the most markers matched within the noise, then the smallest
RMS, wins.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from .ekf import Estimate, JerkEKF
from .errors import TrackingError
from .ik import rigid_alignment, solve_ik
from .kernels import FORBIDDEN, assignment_costs, place_points
from .model import MarkerModel
from .sources.base import MarkerData

Array = npt.NDArray[np.float64]
RANDOM_STARTS = 16
"""Random poses tried (besides the neutral and mid-range ones) when a track starts without labels."""
ORIENTATIONS = 24
"""Orientations of a floating base tried per start pose (the cube's rotations)."""
ICP_ROUNDS = 8
"""Match-then-fit rounds per start pose at most."""
MATCH_SIGMAS = 5.0
"""A point within this many marker stds of a model marker counts as matched at the start."""


@dataclass
class AssignmentCounts:
    """What the labeller did (mutable counters).

    Attributes:
        frames: Frames labelled.
        points: Points received.
        assigned: Points given to a marker.
        searches: Starts (and re-starts) labelled by IK over candidate assignments.
        relabelled: With a hint: points given another marker than their label said.
    """

    frames: int = 0
    points: int = 0
    assigned: int = 0
    searches: int = 0
    relabelled: int = 0

    @property
    def unassigned(self) -> int:
        """Points left out (stray reflections, or markers beyond the gate)."""
        return self.points - self.assigned

    def summary(self) -> str:
        """One line: frames, points, assigned, unassigned, searches, relabelled."""
        return (
            f"labelled {self.frames} frames: {self.assigned} of {self.points} points assigned, {self.unassigned} left out, "
            f"{self.searches} searches, {self.relabelled} relabelled"
        )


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
    """Root poses (7,) putting the root body's markers on points: every point triple whose distances match the root's
    widest marker triangle to `tolerance` [m], aligned by Kabsch; those that place the most root markers kept."""
    root = np.flatnonzero(model.root_markers)
    if len(root) < 3 or len(points) < 3:
        return []
    neutral = model.neutral()
    reference = model.positions(neutral)[root]
    d_ref = np.linalg.norm(reference[:, None] - reference[None], axis=2)
    triangles = [(a, b, c) for a in range(len(root)) for b in range(a + 1, len(root)) for c in range(b + 1, len(root))]
    a, b, c = max(triangles, key=lambda abc: min(d_ref[abc[0], abc[1]], d_ref[abc[1], abc[2]], d_ref[abc[0], abc[2]]))
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    placements: list[tuple[int, Array]] = []
    for i, j in zip(*np.nonzero(np.abs(d - d_ref[a, b]) < tolerance)):
        for k in np.flatnonzero((np.abs(d[j] - d_ref[b, c]) < tolerance) & (np.abs(d[i] - d_ref[a, c]) < tolerance)):
            motion = rigid_alignment(reference[[a, b, c]], points[[i, j, k]])
            placed = reference @ motion.rotation.T + motion.translation
            on_points = int(np.count_nonzero(np.min(np.linalg.norm(placed[:, None] - points[None], axis=2), axis=1) < tolerance))
            placements.append((on_points, pin.SE3ToXYZQUAT(motion * pin.XYZQUATToSE3(neutral[:7]))))
    most = max((n for n, _ in placements), default=0)
    return [pose for n, pose in placements if n == most]


def _bases(model: MarkerModel, points: Array, tolerance: float) -> list[Array]:
    """Root poses (7,) to start from: those the root markers allow (`_root_placements`), else the neutral
    pose turned through the cube's rotations and centred on the points; ([] for a fixed base)."""
    if not model.floating:
        return []
    roots = _root_placements(model, points, tolerance)
    if roots:
        return roots
    centre, neutral = points.mean(axis=0), model.neutral()
    bases = []
    for rot in Rotation.create_group("O").as_matrix()[:ORIENTATIONS]:
        posed = neutral.copy()
        placement = pin.XYZQUATToSE3(neutral[:7])
        placement.rotation = rot @ placement.rotation
        posed[:7] = pin.SE3ToXYZQUAT(placement)
        posed[:3] += centre - model.positions(posed).mean(axis=0)
        bases.append(posed[:7])
    return bases


def _fit_labels(model: MarkerModel, points: Array, q0: Array, tight: float) -> tuple[tuple[int, float], npt.NDArray[np.int64], Array]:
    """Iterative closest points over the kinematics from q0: ((markers matched within `tight` [m], -RMS [m]), matching, q)."""
    q, matching, radius = q0, None, 0.5 * model.size_m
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


def search_assignment(model: MarkerModel, points: Array, last: Array | None = None, seed: int = 0) -> npt.NDArray[np.int64]:
    """Point index per marker (M,), -1 = missing, for a frame with no prediction: IK over candidate assignments.

    Tried in turn until every marker is matched at the noise level: the last estimate; the neutral
    and mid-range joint poses at every candidate root pose (`_bases`); random joint poses at the
    two best root poses. The labelling with the most markers within `MATCH_SIGMAS` marker stds,
    then the smallest RMS, wins.

    Args:
        model: The marker model.
        points: The frame's points (K, 3) [m], unlabelled.
        last: The last estimate's configuration (nq,), tried first.
        seed: Seed of the random start poses.
    """
    if len(points) == 0:
        return np.full(model.n_markers, -1, dtype=np.int64)
    tight = MATCH_SIGMAS * float(np.max(model.marker_std))
    enough = (min(model.n_markers, len(points)), -2.0 * float(np.max(model.marker_std)))
    neutral = model.neutral()
    mid = neutral.copy()
    bounded = np.isfinite(model.lower) & np.isfinite(model.upper)
    mid[bounded] = 0.5 * (model.lower[bounded] + model.upper[bounded])
    rng = np.random.default_rng(seed)
    tried: list[tuple[tuple[int, float], npt.NDArray[np.int64], Array]] = []

    def done() -> bool:
        return bool(tried) and max(tried, key=lambda r: r[0])[0] >= enough

    def starts() -> Iterator[Array]:
        if last is not None:
            yield last
        bases = _bases(model, points, tight) or [neutral[:7]]
        for base in bases:
            for joints in (neutral, mid):
                yield np.concatenate([base, joints[7:]]) if model.floating else joints
        best_bases = sorted(tried, key=lambda r: r[0], reverse=True)[:2]
        for _ in range(RANDOM_STARTS):
            joints = model.random_configuration(rng, margin=0.1)
            for _, _, q in best_bases if model.floating else [(None, None, joints)]:
                yield np.concatenate([q[:7], joints[7:]]) if model.floating else joints

    for q0 in starts():
        tried.append(_fit_labels(model, points, q0, tight))
        if done():
            break
    return max(tried, key=lambda r: r[0])[1]


class LabellingFilter:
    """A JerkEKF fed with unlabelled points: each frame's points labelled by the filter's prediction.

    Args:
        ekf: The filter (its model, noise and gate are used for the labelling).
        hint: True when frames come labelled but the labels are only a hint (`--relabel`): a
            (re)start takes them as given; False (`--unlabelled`): a (re)start searches.
        seed: Seed of the start search's random poses.

    Attributes:
        counts: AssignmentCounts.
        marker_point: The last frame's point index per marker (M,), -1 = missing.
    """

    def __init__(self, ekf: JerkEKF, hint: bool = False, seed: int = 0) -> None:
        self.ekf = ekf
        self.model = ekf.model
        self.hint = hint
        self.seed = seed
        self.counts = AssignmentCounts()
        self.marker_point = np.full(self.model.n_markers, -1, dtype=np.int64)
        self._costs = np.empty((self.model.n_markers, 0))

    def step(self, t: float, points: npt.ArrayLike) -> Estimate:
        """Label the frame's points and step the filter with them.

        Args:
            t: Time of the frame [s].
            points: With hint=False, the points (K, 3) [m] in any order (NaN rows are dropped);
                with hint=True, the labelled frame (M, 3) [m], NaN = missing.
        """
        frame = self.label(t, points)
        return self.ekf.step(t, frame)

    def predict(self, t: float) -> Estimate:
        """The filter's estimate at time t [s] without a measurement (`JerkEKF.predict`)."""
        return self.ekf.predict(t)

    def label(self, t: float, points: npt.ArrayLike) -> Array:
        """The frame (M, 3) [m] in model order that `step` gives the filter (labels matched; see `step`)."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        ekf, m, counts = self.ekf, self.model.n_markers, self.counts
        if self.hint and len(points) != m:
            raise TrackingError(f"frame at t={t} s has {len(points)} markers; a labelled frame (hint) needs {m}")
        if ekf.restarts_at(t):
            if np.isinf(points).any():
                raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
            rows = np.flatnonzero(~np.isnan(points).any(axis=1))
            if self.hint:
                marker_point = np.where(np.isin(np.arange(m), rows), np.arange(m), -1)
            else:
                found = search_assignment(self.model, np.ascontiguousarray(points[rows]), ekf.q if ekf.initialized else None, self.seed)
                marker_point = np.where(found >= 0, rows[found], -1)
                counts.searches += 1
            frame, n_points = frame_from(points, marker_point), len(rows)
        else:
            frame, marker_point, n_points = self._match(t, points)
        self.marker_point = marker_point
        assigned = marker_point >= 0
        counts.frames += 1
        counts.points += n_points
        counts.assigned += int(np.count_nonzero(assigned))
        if self.hint:
            counts.relabelled += int(np.count_nonzero(marker_point[assigned] != np.flatnonzero(assigned)))
        return frame

    def _match(self, t: float, points: Array) -> tuple[Array, npt.NDArray[np.int64], int]:
        """`match_points` by minimum-cost assignment on the Mahalanobis distance to the prediction at t, and the count of points."""
        m, k = self.model.n_markers, len(points)
        positions, jac, cov = self.ekf.predicted_markers(t)
        if self._costs.shape != (m, k + m):
            self._costs = np.empty((m, k + m))
        n_points = assignment_costs(cov, jac, positions, self.ekf.variance, points, self.ekf.gate, self._costs)
        if n_points < 0:
            raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
        frame, marker_point, _ = match_points(self._costs, points)
        return frame, marker_point, n_points


def labelled_frames(labeller: LabellingFilter, source: Iterable[tuple[float, Array]]) -> Iterator[tuple[float, Array]]:
    """A live source's frames labelled in model order, for a loop that steps `labeller.ekf` with each (as `filter_source` does)."""
    for t, points in source:
        yield t, labeller.label(t, points)


def label_recording(model: MarkerModel, data: MarkerData, hint: bool = False, seed: int = 0) -> tuple[MarkerData, AssignmentCounts]:
    """A recording's points labelled by a filter pass: (the recording in model order, what the labelling did).

    Args:
        model: The marker model.
        data: With hint=False, points in any column order and count (labels ignored, NaN =
            no point); with hint=True, the recording matched to the model's markers.
        hint: Labels are a hint (`--relabel`) rather than absent (`--unlabelled`).
        seed: Seed of the start search.
    """
    if hint and data.markers.shape[1] != model.n_markers:
        raise TrackingError(f"markers have {data.markers.shape[1]} columns, the model {model.n_markers}; match them by label first")
    labeller = LabellingFilter(JerkEKF(model), hint=hint, seed=seed)
    frames = np.empty((len(data), model.n_markers, 3))
    for k, (t, frame) in enumerate(data):
        frames[k] = labeller.label(t, frame)
        labeller.ekf.step(t, frames[k])
    return MarkerData(data.times, frames, model.marker_names, data.rate), labeller.counts
