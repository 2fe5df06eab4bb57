"""Our JerkEKF against biorbd's tuned KalmanReconsMarkers, from a fixture of biorbd's figures.

`tests/fixtures/biorbd_index_finger.json` is written by
`python benchmarks/bench_biorbd.py --fixture tests/fixtures/biorbd_index_finger.json` (biorbd is a
benchmark dependency only): for each recording, biorbd's RMSE per joint [rad] at its best
noiseFactor / errorFactor, chosen against the truth of that very recording. Here the same
recording is simulated again from the fixture's settings and seed and tracked by the JerkEKF the
way `artic-est track` does it: the plugin's model with its jerk spectral density scaled to the
recording by maximum likelihood (`tune_jerk_psd`, no truth involved, over the first `TUNE_S`
seconds as the command does). Both are scored over the fixture's window (frames with
time >= window_start_s: the first half second of convergence is left out for both).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import filter_recording, tracking_errors, tune_jerk_psd

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "biorbd_index_finger.json"
TUNE_S = 20.0
"""Seconds of the recording the jerk scale is tuned on [s]."""
RMSE_RATIO_MAX = 1.02
"""Our RMSE per joint may be at most this times biorbd's. Both filters run the same white-jerk model,
so at the same noise ratio they agree to ~1 %; biorbd's figure is the best of a 20-point grid picked
against the truth of this recording, ours is tuned without the truth: the 2 % covers that selection
advantage (the largest ratio seen when the fixture was written was 1.017)."""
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
    tuned, _ = tune_jerk_psd(model, data.head(TUNE_S))
    track, _ = filter_recording(tuned, data)
    window = track.time >= SPEC["window_start_s"]
    columns = [tuned.joint_tangent_index(j) for j in SPEC["joints"]]
    errors = tracking_errors(tuned, track, truth.time, truth.q)[window][:, columns]
    q_std = track.q_std[window][:, columns]

    rmse = np.sqrt((errors**2).mean(axis=0))
    biorbd_rmse = np.array(case["biorbd"]["rmse_rad"])
    worse = {
        j: (round(float(np.degrees(a)), 3), round(float(np.degrees(b)), 3))
        for j, a, b in zip(SPEC["joints"], rmse, biorbd_rmse)
        if a > RMSE_RATIO_MAX * b
    }
    assert not worse, f"RMSE [deg] (ours, biorbd tuned) above {RMSE_RATIO_MAX} x biorbd's on {worse}"

    coverage = (np.abs(errors) <= 2.0 * q_std).mean(axis=0)
    lo, hi = COVERAGE_RANGE
    outside = {j: round(float(c), 4) for j, c in zip(SPEC["joints"], coverage) if not lo <= c <= hi}
    assert not outside, f"2-sigma coverage outside [{lo}, {hi}]: {outside}"
