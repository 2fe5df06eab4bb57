"""Unlabelled markers labelled by the filter: each frame's points matched to the predicted markers.

A source may give points without labels (`--unlabelled`: any order, any count, stray reflections
included) or labels that cannot be trusted (`--relabel`: labels are a hint). While the track
runs, points are assigned to markers by minimum-cost assignment
(`scipy.optimize.linear_sum_assignment`) on the squared Mahalanobis distance to each marker's
prediction, r' (J P Jᵀ + σ² I)⁻¹ r, with a "missing" choice per marker at the filter's own gate:
a marker takes a point only if it is inside the gate and no cheaper labelling of the frame
exists, so a label swap becomes a re-match and a stray point is left out.

When the track (re)starts there is no prediction: with a hint (`--relabel`) the frame is taken
as labelled; without one, the labelling comes from the start search (`assignment_search`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import TrackingError
from ..kernels import assignment_costs, missing_age
from ..sources.base import MarkerData
from .ekf import Estimate, JerkEKF
from .label_search import CONFIDENT_RMS_SIGMAS, MATCH_SIGMAS, fit_labels, frame_from, match_points, search_assignment

Array = npt.NDArray[np.float64]
START_TRIES = 5
"""Frames tried (START_SPACING_S apart) for a confident start before the best labelling is taken."""
START_SPACING_S = 0.05
RECAPTURE_S = 0.25
"""A marker without a point this long while points are left over has its labelling fitted again (as the labelled
filter restarts on a marker gated this long) ..."""
RECAPTURE_BACKOFF_S = 1.0
"""... and after a fit that found nothing better, not again before this long (a fit costs about 1-5 ms)."""
RESEARCH_S = 1.0
"""A marker still without a point this long (points left over, the fits found nothing better) has the frame labelled by
the start search, from the current pose and random ones: the fit starts from a pose that drifted while the marker was
hidden (the real glove's thumb tip, left out for 31 s of 60) and cannot reach it. A search costs 0.04-0.2 s on the glove, so
the next waits twice as long as the last wait after one that found nothing better (2, 4, 8, ... s), this long after one that did."""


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
        self._tries, self._next_search = 0, -np.inf
        self._missing_since = np.full(self.model.n_markers, np.inf)
        self._next_recapture = -np.inf
        self._research_wait, self._next_research = RESEARCH_S, -np.inf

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
                marker_point = self._start(t, np.ascontiguousarray(points[rows]), rows)
            frame, n_points = frame_from(points, marker_point), len(rows)
        else:
            frame, marker_point, n_points = self._match(t, points)
            recaptured = self._recapture(t, points, marker_point, n_points)
            if recaptured is not None:
                marker_point, frame = recaptured, frame_from(points, recaptured)
        self.marker_point = marker_point
        assigned = marker_point >= 0
        counts.frames += 1
        counts.points += n_points
        counts.assigned += int(np.count_nonzero(assigned))
        if self.hint:
            counts.relabelled += int(np.count_nonzero(marker_point[assigned] != np.flatnonzero(assigned)))
        return frame

    def _start(self, t: float, points: Array, rows: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Point per marker (into the frame's rows) when the track (re)starts: a confident search, or none yet.

        A labelling that is not confident is not used: the frame gives the filter nothing and the
        next search comes `START_SPACING_S` later; after `START_TRIES` tries the best one is taken.
        """
        none = np.full(self.model.n_markers, -1, dtype=np.int64)
        if t < self._next_search:
            return none
        last = self.ekf.q if self.ekf.initialized else None
        found = search_assignment(self.model, points, last, self.seed, last_try=self._tries + 1 >= START_TRIES)
        self.counts.searches += 1
        self._tries += 1
        if not found.confident and self._tries < START_TRIES:
            self._next_search = t + START_SPACING_S
            return none
        self._tries, self._next_search = 0, -np.inf
        return np.where(found.marker_point >= 0, rows[found.marker_point], -1)

    def _recapture(self, t: float, points: Array, marker_point: npt.NDArray[np.int64], n_points: int) -> npt.NDArray[np.int64] | None:
        """A better labelling when a marker has had no point for `RECAPTURE_S` while points were left over, else None.

        The gate keeps a marker out whose point the filter no longer predicts (the track drifted
        while it was hidden); the labelled filter would then restart on the marker's persistent
        gating, but here the point is only left over. So the labelling is fitted again from the
        current pose (iterative closest points over the kinematics); if it labels more markers at
        the noise level, it is taken and the track restarts from it by IK; if not, the next try
        waits `RECAPTURE_BACKOFF_S`.
        """
        age = missing_age(marker_point, n_points, t, self._missing_since)
        if age <= RECAPTURE_S or t < self._next_recapture:
            return None
        n_assigned = int(np.count_nonzero(marker_point >= 0))
        sigma = float(np.max(self.model.marker_std))
        rows = np.flatnonzero(~np.isnan(points).any(axis=1))
        kept = np.ascontiguousarray(points[rows])
        (matched, minus_rms), found, _ = fit_labels(self.model, kept, self.ekf.q, MATCH_SIGMAS * sigma)
        self.counts.searches += 1
        better = matched > n_assigned and -minus_rms <= CONFIDENT_RMS_SIGMAS * sigma
        if not better and age > RESEARCH_S and t >= self._next_research:
            searched = search_assignment(self.model, kept, self.ekf.q, self.seed, last_try=False)
            self.counts.searches += 1
            found = searched.marker_point
            better = searched.matched > n_assigned and searched.rms_m <= CONFIDENT_RMS_SIGMAS * sigma  # strays may stay
            self._research_wait = RESEARCH_S if better else 2.0 * self._research_wait
            self._next_research = t + self._research_wait
        if better:
            self._missing_since[:] = np.inf
            self.ekf.lose_track()  # this frame restarts it, by IK on the new labelling
            return np.where(found >= 0, rows[found], -1)
        self._next_recapture = t + RECAPTURE_BACKOFF_S
        return None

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
