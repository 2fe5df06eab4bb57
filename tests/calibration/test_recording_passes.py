"""The whole-recording fit's filter passes (recording_passes.py): forked equals serial, a gated marker counted at the gate."""

from __future__ import annotations

import copy

import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.recording import fit_recording
from artic_est.calibration.recording_passes import _run
from artic_est.sources import simulate
from artic_est.tracking.ekf import JerkEKF

from conftest import INDEX_FINGER, assert_close
from subjects import subject


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_the_fit_forked_over_two_processes_equals_the_serial_one(finger):
    truth = subject(finger)
    data, _ = simulate(finger, seconds=2.0, rate=480.0, noise=0.003, occlusion=0.1, seed=4, params=truth)
    start = calibrate(finger, data.markers, frames=100)
    begin = finger.with_params(start.params)
    serial = fit_recording(begin, data.times, data.markers, start.information, workers=1)
    forked = fit_recording(begin, data.times, data.markers, start.information, workers=2)
    assert serial.passes == forked.passes and serial.iterations >= 2
    assert_close(forked.params, serial.params, atol=1e-12)
    before = JerkEKF(begin)
    for t, frame in data:
        before.step(t, frame)
    assert forked.log_likelihood > before.log_likelihood  # the fit raised the likelihood


def test_the_fits_likelihood_counts_a_gated_marker_as_one_at_the_gate(finger):
    """Moving a marker across the gate changes the fit's likelihood continuously (the filter's own jumps ~6 nats)."""
    data, truth = simulate(finger, seconds=2.1, rate=480.0, noise=0.003, occlusion=0.1, seed=3)
    settled = _run(finger, data.times[:960], data.markers[:960], False)
    clean = truth.markers_clean[960] + 0.0

    def change(shift_m: float) -> tuple[bool, float, float]:
        trial, frame = copy.deepcopy(settled), clean.copy()
        frame[3, 1] += shift_m
        before, own = trial.likelihood, trial.log_likelihood
        trial.frame = 959  # the last row it keeps
        gated = bool(trial.step(float(data.times[960]), frame).gated[3])
        return gated, trial.likelihood - before, trial.log_likelihood - own

    inside, outside = 0.0, 0.05
    assert not change(inside)[0] and change(outside)[0]
    for _ in range(40):  # bisect to the gate
        middle = 0.5 * (inside + outside)
        inside, outside = (inside, middle) if change(middle)[0] else (middle, outside)
    (_, used, used_own), (_, gated, gated_own) = change(inside), change(outside)
    assert abs(gated - used) < 1.0
    assert used_own - gated_own > 3.0  # the filter's own log-likelihood jumps there
