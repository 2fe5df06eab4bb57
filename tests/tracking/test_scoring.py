"""A track scored against a truth: the rows left out to settle, and each coordinate's RMSE and 2σ coverage by hand."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.tracking.recording import Track
from artic_est.tracking.scoring import score_track, settled_rows

from conftest import CHAIN, CHAIN_FLOATING


def flat_track(model: MarkerModel, time: np.ndarray, q_std: np.ndarray) -> Track:
    """A Track at the neutral pose with the given stds (K, nv): what score_track reads is its time and q_std."""
    k, zeros = len(time), np.zeros((len(time), model.nv))
    return Track(time, np.tile(model.neutral(), (k, 1)), zeros, zeros, q_std, np.zeros(k), np.zeros(k, np.int64),
                 np.zeros((k, model.n_markers), bool), np.zeros((k, model.n_markers), bool), np.zeros((k, model.nv, model.nv)))  # fmt: skip


def test_settled_rows_leave_out_the_first_seconds_but_at_most_a_tenth() -> None:
    time = 3.0 + np.arange(200) / 10.0  # 20 s at 10 Hz, starting at 3 s
    assert settled_rows(time, settle_s=1.0) == 10  # t < 4.0 s: 10 rows, within a tenth (20)
    assert settled_rows(time, settle_s=5.0) == 20  # 50 rows early, capped at a tenth
    assert settled_rows(time, settle_s=0.0) == 0 and settled_rows([], settle_s=1.0) == 0
    assert settled_rows(np.arange(200) * 0.1, settle_s=0.3) == 3  # 0.30000000000000004 s counts as 0.3 s


def test_score_track_is_the_rmse_and_coverage_of_the_settled_rows() -> None:
    model = MarkerModel.from_yaml(CHAIN)  # j_rev (revolute), j_pri (prismatic), j_cont (continuous)
    time = np.arange(20) / 10.0  # settle 0.5 s: 5 rows early, 2 (a tenth) left out
    errors = np.zeros((20, model.nv))
    errors[:, 0] = 0.01 * (-1.0) ** np.arange(20)
    errors[7, 0] = 0.05  # outside 2σ = 0.02
    errors[:2, 0] = 10.0  # in the left-out rows: counts for nothing
    errors[:, 1] = 0.002
    errors[:, 2] = np.linspace(0.0, 0.19, 20)
    q_std = np.tile([0.01, 0.002, 0.05], (20, 1))
    scores = score_track(model, flat_track(model, time, q_std), errors, settle_s=0.5)
    assert [s.name for s in scores] == list(model.tangent_names) == ["j_rev", "j_pri", "j_cont"]
    assert [s.linear for s in scores] == [False, True, False]
    assert scores[0].rmse == pytest.approx(np.sqrt((17 * 0.01**2 + 0.05**2) / 18), rel=1e-12)
    assert scores[0].coverage == pytest.approx(17 / 18, rel=1e-12)
    assert scores[1].rmse == pytest.approx(0.002, rel=1e-12) and scores[1].coverage == 1.0  # 0.002 within 2σ = 0.004
    tail = np.linspace(0.0, 0.19, 20)[2:]  # 0.02, 0.03, ..., 0.19: 0.02 to 0.10 within 2σ = 0.1
    assert scores[2].rmse == pytest.approx(np.sqrt(np.mean(tail**2)), rel=1e-12)
    assert scores[2].coverage == pytest.approx(9 / 18, rel=1e-12)


def test_a_floating_base_scores_its_position_in_metres() -> None:
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    time = np.arange(10) / 10.0
    scores = score_track(model, flat_track(model, time, np.ones((10, model.nv))), np.zeros((10, model.nv)))
    assert [s.name for s in scores[:6]] == ["base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz"]
    assert [s.linear for s in scores] == [True] * 3 + [False] * 3 + [False, True, False]
    assert all(s.rmse == 0.0 and s.coverage == 1.0 for s in scores)
