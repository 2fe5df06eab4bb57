"""The whole-recording calibration (recording.py, `frames="all"` with times): near its floor, increasing times, the
config's conventions kept.
"""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.identifiability import DEFAULT_THRESHOLD, frame_information
from artic_est.errors import CalibrationError
from artic_est.sources import simulate
from artic_est.tracking.recording import refines_by_default

from conftest import INDEX_FINGER
from subjects import subject


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_whole_recording_calibration_is_near_its_floor(finger):
    """frames="all" with times: the filter-likelihood fit of every frame, started from the joint solve on 200.

    Every identifiable length and offset within 2.5x (measured 2.3x, the proximal markers along the
    finger; the rest <= 1.1x) the per-frame Cramér-Rao floor of all the frames."""
    truth = subject(finger)
    data, truth_run = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=1, params=truth)
    whole = calibrate(finger, data.markers, frames="all", times=data.times)
    assert whole.recording_frames == len(data)
    assert not refines_by_default(whole.model)  # consistent already: `track` tracks it as calibrated
    k = slice(finger.params.segments.start, None)  # lengths and offsets: the same parametrisation in both
    free = np.flatnonzero(finger.params.std > 0)
    seen = ~np.isnan(data.markers).any(axis=2)
    information = frame_information(finger.with_params(truth), truth, truth_run.q[: len(data)], seen)[np.ix_(free, free)]
    floor = np.zeros(len(truth))
    floor[free] = np.sqrt(np.diag(np.linalg.inv(information + np.diag(1.0 / finger.params.std[free] ** 2))))
    identifiable = [i for i in range(k.start, len(truth)) if not whole.prior_decided[i]]
    ratio = np.abs(whole.params - truth)[identifiable] / floor[identifiable]
    assert ratio.max() <= 2.5, dict(zip(np.array(finger.params.names)[identifiable], ratio.round(2)))


def test_whole_recording_needs_increasing_times(finger):
    data, _ = simulate(finger, seconds=0.5, rate=100.0, seed=2)
    with pytest.raises(CalibrationError, match="times"):
        calibrate(finger, data.markers, frames="all", times=data.times[::-1])


def test_whole_recording_calibration_keeps_the_configs_conventions(finger):
    """Along the directions the data leave to the priors (where the zero pose puts a lone marker) the input's values stay.

    The joint solve that starts the fit drifts there (the distal marker turned 17° about its joint in
    one measured case: a 16° DIP bias); the start takes only its told part."""
    truth = subject(finger)
    data, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=1, params=truth)
    whole = calibrate(finger, data.markers, frames="all", times=data.times)
    std = finger.params.std
    free = std > 0
    ratios, vectors = np.linalg.eigh(std[free, None] * whole.information[np.ix_(free, free)] * std[None, free])
    conventions = vectors[:, ratios < DEFAULT_THRESHOLD]
    assert conventions.shape[1] >= 1
    moved = ((whole.params - finger.p)[free] / std[free]) @ conventions  # in prior stds
    assert np.abs(moved).max() < 0.05, moved.round(3)
