"""`refine_on_recording` (refine.py, `track --refine`): a right model kept right, a 20-frame calibration rescued, the fit
from such a far start climbing again (ParameterEKF's
own steps: tests/tracking/test_parameter_ekf.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.recording import MAX_RESTARTS, fit_recording, recording_information
from artic_est.sources import simulate
from artic_est.tracking.recording import tune_jerk_psd

from conftest import INDEX_FINGER
from subjects import score, subject


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module")
def rough_subject(finger):
    """(truth, its 20-frame calibration from a 6 s recording, another 6 s recording to track, its truth): a subject 12 % off."""
    truth = subject(finger)
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=31, params=truth)
    trial, trial_truth = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=32, params=truth)
    return truth, calibrate(finger, rom.markers, frames=20), trial, trial_truth


def test_refine_keeps_a_right_model_right(finger):
    """The quick-start case (the config is the subject): calibrated from 200 frames of one recording,
    refined and tracked on another, within 1.75x the true model's RMSE, 2σ coverage >= 0.85."""
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=21)
    result = calibrate(finger, rom.markers, frames=200)
    trial, truth = simulate(finger, seconds=8.0, rate=480.0, noise=0.003, occlusion=0.1, seed=22)
    ideal, _ = score(finger, trial, truth)
    refined, coverage = score(result.model, trial, truth, refine=True)
    assert np.all(refined <= 1.75 * ideal + np.radians(0.2)), np.degrees([refined, ideal])  # measured 1.0-1.6x
    assert coverage.min() >= 0.85


def test_refine_on_the_tracked_recording_rescues_a_20_frame_calibration(finger, rough_subject):
    """20 frames calibrate a subject 12 % off only roughly (here 2.9-4.0x the true model's RMSE, PIP / DIP 3.1 / 3.3x);
    `track --refine` (the filter-likelihood fit on the tracked recording, the calibration's posterior its prior) brings
    the PIP and DIP to the true model's accuracy with an honest σ, and every joint well below the rough model's error.

    The MCP stays at 2.2-2.4x here (coverage 0.5-0.7): on this 6 s recording the likelihood's maximum, 42 nats above the
    truth's, has the base turned ~25 mrad about the flex axis, which the small MCP abduction hardly tells from a flex
    offset (measured the same from 10 s and with the climb stopped early, 2.1x). The benchmark, on 20 s: 1.0-1.3x."""
    truth, result, trial, trial_truth = rough_subject
    ideal, _ = score(finger.with_params(truth), trial, trial_truth)
    rough, _ = score(result.model, trial, trial_truth)
    refined, coverage = score(result.model, trial, trial_truth, refine=True)
    pip_dip = slice(2, 4)
    assert np.max(rough / ideal) > 2.0  # what 20 frames leave
    assert np.all(refined[pip_dip] <= 1.3 * ideal[pip_dip]), np.degrees([refined, ideal, rough])  # measured 0.97 / 1.08x
    assert np.all(refined <= 0.7 * rough), np.degrees([refined, rough])  # measured 0.32-0.65x
    assert np.all(refined <= 2.6 * ideal), np.degrees([refined, ideal])  # the MCP: measured 2.2 / 2.4x (above)
    assert np.all((coverage[pip_dip] >= 0.85) & (coverage[pip_dip] <= 0.995)), coverage  # measured 0.93 / 0.92


def test_from_a_far_start_the_fit_climbs_again_while_it_still_gains(finger, rough_subject):
    """`fit_recording(restarts=...)` from a 20-frame calibration: the first climb's basis (scaled by that calibration's
    posterior) stops short; climbing again from a basis scaled where it ended reaches a likelihood well above (measured
    +24.7 nats) with the DIP length, the weakest told, nearer the truth (measured -3.9 -> +1.1 mm)."""
    truth, result, trial, _ = rough_subject
    tuned, _ = tune_jerk_psd(result.model, trial)
    start, _ = recording_information(tuned, tuned.p, trial.times, trial.markers)
    covariance = tuned.param_covariance
    fits = [fit_recording(tuned, trial.times, trial.markers, start, covariance=covariance, restarts=n) for n in (0, MAX_RESTARTS)]
    assert fits[1].log_likelihood > fits[0].log_likelihood + 10.0, [f.log_likelihood for f in fits]
    dip = finger.params.index("dip_flex.length")
    assert abs(fits[1].params[dip] - truth[dip]) < abs(fits[0].params[dip] - truth[dip])
