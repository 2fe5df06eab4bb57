"""A labelling without a prediction: the minimum-cost matching, and the start search from any pose (root placements, ICP, branches)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.kernels import FORBIDDEN
from artic_est.tracking.label_search import fit_labels, frame_from, match_points, search_assignment

from conftest import CHAIN_FLOATING, INDEX_FINGER, ROOT, assert_close
from tracks import shuffled

HAND = ROOT / "plugins" / "hand" / "model.yaml"
GATE = 11.3  # a marker's cost of staying missing


def cheapest_by_enumeration(costs: np.ndarray, n_points: int) -> float:
    """The least total cost over every labelling (each marker a distinct point or missing), by brute force."""
    n_markers = costs.shape[0]
    best = np.inf
    for choice in itertools.product(range(-1, n_points), repeat=n_markers):
        taken = [k for k in choice if k >= 0]
        if len(taken) == len(set(taken)):
            best = min(best, sum(GATE if k < 0 else costs[i, k] for i, k in enumerate(choice)))
    return best


def test_match_points_takes_the_cheapest_labelling_and_no_forbidden_pair() -> None:
    rng = np.random.default_rng(0)
    n_markers, n_points = 4, 3
    points = rng.normal(size=(n_points, 3))
    for trial in range(20):
        costs = np.full((n_markers, n_points + n_markers), FORBIDDEN)
        costs[:, :n_points] = rng.uniform(0.0, 2 * GATE, (n_markers, n_points))
        costs[:, :n_points][rng.random((n_markers, n_points)) < 0.3] = FORBIDDEN  # outside the gate
        np.fill_diagonal(costs[:, n_points:], GATE)
        frame, marker_point, n = match_points(costs, points)
        seen = marker_point >= 0
        total = costs[seen, marker_point[seen]].sum() + GATE * np.count_nonzero(~seen)
        assert total == pytest.approx(cheapest_by_enumeration(costs, n_points), rel=1e-12), trial
        assert np.all(costs[seen, marker_point[seen]] < FORBIDDEN) and n == seen.sum()
        assert len(set(marker_point[seen])) == n  # a point to one marker at most
        assert np.array_equal(np.isnan(frame), np.isnan(frame_from(points, marker_point)))
        assert_close(frame[seen], frame_from(points, marker_point)[seen], atol=0.0)
        assert_close(frame[seen], points[marker_point[seen]], atol=0.0)


def test_the_start_search_labels_the_fixed_base_finger_and_fit_labels_keeps_a_right_labelling() -> None:
    model = MarkerModel.from_yaml(INDEX_FINGER)
    rng = np.random.default_rng(3)
    for trial in range(3):
        q = model.random_configuration(rng, margin=0.1)
        frame = model.positions(q) + rng.normal(0, 0.001, (model.n_markers, 3))
        points, owner = shuffled(frame, rng)
        found = search_assignment(model, points, seed=trial)
        assert found.confident and found.matched == model.n_markers
        assert np.array_equal(owner[found.marker_point], np.arange(model.n_markers))
        assert found.rms_m < 3 * 0.001 * np.sqrt(3)
        (matched, minus_rms), matching, _ = fit_labels(model, points, q, tight=0.005)
        assert matched == model.n_markers and -minus_rms == pytest.approx(found.rms_m, rel=0.5)
        assert np.array_equal(matching, found.marker_point)
    empty = search_assignment(model, np.empty((0, 3)))
    assert empty.matched == 0 and not empty.confident and np.all(empty.marker_point == -1)


@pytest.mark.parametrize(("config", "margin", "trials"), [(CHAIN_FLOATING, 0.1, 3), (HAND, 0.3, 2)], ids=["chain_floating", "hand"])
def test_the_start_search_labels_a_floating_body_in_any_pose(config, margin: float, trials: int) -> None:
    model = MarkerModel.from_yaml(config)
    rng = np.random.default_rng(5)
    for trial in range(trials):
        q = model.random_configuration(rng, margin=margin)
        q[:3] += rng.uniform(-0.3, 0.3, 3)
        turn = rng.normal(size=4)
        q[3:7] = turn / np.linalg.norm(turn)
        frame = model.positions(q) + rng.normal(0, 0.001, (model.n_markers, 3))
        points, owner = shuffled(frame, rng, strays=1, spread_m=0.05)
        found = search_assignment(model, points, seed=trial)
        marker_point = found.marker_point
        seen = marker_point >= 0
        right = owner[marker_point[seen]] == np.flatnonzero(seen)
        assert np.count_nonzero(right) >= model.n_markers - 1  # a stray within the noise of a marker may take its place
