"""Compiled labelling (kernels/assignment.py): the gated Mahalanobis costs, the frame placed from an assignment, a marker's missing age."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.kernels import FORBIDDEN, assignment_costs, missing_age, place_points
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.label_search import match_points

from conftest import INDEX_FINGER, assert_close


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_costs_are_the_mahalanobis_distances_to_the_prediction(finger: MarkerModel) -> None:
    rng = np.random.default_rng(0)
    data, _ = simulate(finger, seconds=0.2, rate=480, noise=0.003, seed=0)
    ekf = JerkEKF(finger)
    for t, frame in data:
        ekf.step(t, frame)
    t = float(data.times[-1]) + 1 / 480
    positions, jac, cov = ekf.predicted_markers(t)
    points = positions[[2, 0, 5]] + rng.normal(0, 0.004, (3, 3))
    points = np.vstack([points, [[np.nan] * 3]])
    costs = np.empty((finger.n_markers, len(points) + finger.n_markers))
    assert assignment_costs(cov, jac, positions, ekf.variance, points, ekf.gate, costs) == 3
    for i in range(finger.n_markers):
        s = jac[i] @ cov[: finger.nv, : finger.nv] @ jac[i].T + ekf.variance[i] * np.eye(3)
        for k in range(3):
            r = points[k] - positions[i]
            d2 = r @ np.linalg.solve(s, r)
            assert costs[i, k] == (pytest.approx(d2, rel=1e-9) if d2 <= ekf.gate else FORBIDDEN)
        assert costs[i, 3] == FORBIDDEN  # the NaN point
        assert costs[i, 4 + i] == pytest.approx(ekf.gate)
    frame, marker_point, n = match_points(costs, points)
    assert list(marker_point[[2, 0, 5]]) == [0, 1, 2] and n == 3
    assert_close(frame[[2, 0, 5]], points[:3])
    assert np.isnan(frame[[1, 3, 4, 6]]).all()
    points[1, 2] = np.inf
    assert assignment_costs(cov, jac, positions, ekf.variance, points, ekf.gate, costs) == -1

def test_place_points_puts_each_marker_at_its_point_and_leaves_missing_and_forbidden_pairs_out() -> None:
    points = np.arange(9.0).reshape(3, 3)
    costs = np.full((3, 6), FORBIDDEN)
    costs[0, 2], costs[1, 0] = 1.0, FORBIDDEN  # marker 1's pair is forbidden: it stays missing
    rows, cols = np.array([0, 1, 2]), np.array([2, 0, 5])  # marker 2 takes its "missing" column
    frame, marker_point = np.zeros((3, 3)), np.zeros(3, dtype=np.int64)
    assert place_points(points, rows, cols, costs, frame, marker_point) == 1
    assert marker_point.tolist() == [2, -1, -1]
    assert_close(frame[0], points[2], atol=0.0)
    assert np.isnan(frame[1:]).all()


def test_missing_age_counts_only_while_points_are_left_over() -> None:
    since = np.full(2, np.inf)
    found, lost = np.array([0, 1]), np.array([0, -1])
    assert missing_age(found, 2, 0.0, since) == 0.0 and np.isinf(since).all()
    assert missing_age(lost, 2, 0.1, since) == 0.0 and since.tolist() == [np.inf, 0.1]  # a point left over: the clock starts
    assert missing_age(lost, 2, 0.35, since) == pytest.approx(0.25)
    assert missing_age(lost, 1, 0.4, since) == 0.0 and np.isinf(since).all()  # nothing left over: not a lost marker
    assert missing_age(lost, 3, 0.5, since) == 0.0 and missing_age(lost, 3, 0.6, since) == pytest.approx(0.1)
    assert missing_age(found, 2, 0.7, since) == 0.0 and np.isinf(since).all()
