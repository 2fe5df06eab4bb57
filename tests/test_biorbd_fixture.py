"""Our JerkEKF against biorbd's tuned KalmanReconsMarkers, from a fixture of biorbd's figures.

`tests/fixtures/biorbd_index_finger.json` is written by
`python benchmarks/bench_biorbd.py --fixture tests/fixtures/biorbd_index_finger.json` (biorbd is a
benchmark dependency only): for each recording, biorbd's RMSE per joint [rad] at its best
noiseFactor / errorFactor, tuned against the truth on that very recording. Here the same
recording is simulated again from the fixture's settings and seed, tracked by the JerkEKF as
`artic-est track` runs it (the plugin's jerk model scaled to the recording by maximum likelihood,
without the truth), and compared over the same window (frames with time >= window_start_s).

biorbd sees the truth when it is tuned, our filter does not: the two land within 2 % of each other
(same [q, qd, qdd] model), so "no worse" is asserted to that statistical tolerance.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from artic_est.model import MarkerModel
from artic_est.sources.sim import simulate
from artic_est.tracking import filter_recording, tracking_errors, tune_jerk_psd

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "biorbd_index_finger.json"
RMSE_RATIO_MAX = 1.02
"""Our RMSE per joint may be at most this times biorbd's truth-tuned RMSE (issue 5: no worse)."""
COVERAGE_RANGE = (0.85, 0.99)
"""Share of frames whose error is within ±2σ, per joint."""

SPEC = json.loads(FIXTURE.read_text())


def _case_id(case: dict) -> str:
    s = case["settings"]
    return f"occlusion{s['occlusion']:g}-seed{s['seed']}"


@pytest.fixture(scope="module")
def model() -> MarkerModel:
    model = MarkerModel.from_plugin(SPEC["model"].removeprefix("plugins/"))
    assert list(model.joint_names) == SPEC["joints"]
    return model


@pytest.mark.parametrize("case", SPEC["cases"], ids=_case_id)
def test_filter_no_worse_than_tuned_biorbd(model: MarkerModel, case: dict) -> None:
    data, truth = simulate(model, **case["settings"])
    tuned, _ = tune_jerk_psd(model, data)
    track, _ = filter_recording(tuned, data)
    window = track.time >= SPEC["window_start_s"]
    columns = [model.joint_tangent_index(j) for j in SPEC["joints"]]
    errors = tracking_errors(model, track, truth.time, truth.q)[window][:, columns]
    q_std = track.q_std[window][:, columns]

    rmse = np.sqrt((errors**2).mean(axis=0))
    biorbd_rmse = np.array(case["biorbd"]["rmse_rad"])
    worse = {j: (round(float(np.degrees(a)), 3), round(float(np.degrees(b)), 3)) for j, a, b in zip(SPEC["joints"], rmse, biorbd_rmse) if a > RMSE_RATIO_MAX * b}
    assert not worse, f"RMSE [deg] (ours, biorbd tuned) above {RMSE_RATIO_MAX} x biorbd's on {worse}"

    coverage = (np.abs(errors) <= 2.0 * q_std).mean(axis=0)
    lo, hi = COVERAGE_RANGE
    outside = {j: round(float(c), 4) for j, c in zip(SPEC["joints"], coverage) if not lo <= c <= hi}
    assert not outside, f"2-sigma coverage outside [{lo}, {hi}]: {outside}"
