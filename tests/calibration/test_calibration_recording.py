"""The whole-recording calibration (recording.py, `frames="all"` with times): near its floor, increasing times, the
config's conventions kept, each coordinate's jerk density tuned (a thumb whose joints move unlike one another).
"""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.identifiability import DEFAULT_THRESHOLD, frame_information
from artic_est.calibration.recording import tune_coordinates
from artic_est.calibration.recording_passes import _Passes
from artic_est.calibration.subjects import perturbed_subject
from artic_est.errors import CalibrationError
from artic_est.sources import simulate
from artic_est.tracking.recording import refines_by_default

from conftest import INDEX_FINGER, MODELS
from subjects import far_turning_reach, posterior_distance, subject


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


def test_each_coordinates_jerk_density_follows_its_own_motion(finger):
    """Sinusoids of one frequency and amplitudes 0.1-0.6 rad: the white-noise-jerk density that predicts each best goes as
    its amplitude² (measured within 0.7-1.8x of that over 3 seeds, a 36x spread), which one scale for all cannot give."""
    rng = np.random.default_rng(0)
    times = np.arange(0.0, 10.0, 1.0 / 480.0)
    amplitude = np.array([0.1, 0.4, 0.6, 0.15])
    q = np.array([0.0, 0.6, 0.8, 0.6]) + amplitude * np.sin(2.0 * np.pi * times[:, None] + rng.uniform(0, 2 * np.pi, 4))
    markers = np.stack([finger.positions(row) for row in q]) + rng.normal(0.0, 0.001, (len(times), finger.n_markers, 3))
    start = np.full(4, 1e3)
    passes = _Passes(finger, times, markers, 1, 9, {"jerk_psd": start})
    psd = tune_coordinates(passes, finger.p, start, len(times))
    shape = psd / amplitude**2
    assert np.all(shape / np.median(shape) > 0.5) and np.all(shape / np.median(shape) < 2.0), psd.round(0)


def test_a_thumb_whose_joints_move_unlike_one_another_is_calibrated_within_its_std():
    """A body no plugin resembles (tests/models/thumb.yaml: a lone marker on the distal phalanx, two on the base), a subject
    off the config in what the markers tell, 20 s at 480 Hz, 2 mm noise: every identifiable length and offset within 3
    of its calibrated std (measured 1.7). With one jerk scale for every joint the fit bent the IP length 6.3 mm off
    (5.5 std) and the distal marker's offset 6.7 mm, 36 nats above the truth's likelihood: the IP joint moves more
    sharply than the compromise's prediction, and a model bent along the weakly told directions fitted it better."""
    thumb = MarkerModel.from_yaml(MODELS / "thumb.yaml")
    truth = perturbed_subject(thumb, np.random.default_rng([3, 0]), 0.0035, told_only=True)
    data, _ = simulate(thumb, seconds=20.0, rate=480.0, noise=0.002, occlusion=0.1, seed=1, params=truth)
    whole = calibrate(thumb, data.markers, frames="all", times=data.times)
    told = [i for i in range(thumb.params.segments.start, len(truth)) if not whole.prior_decided[i]]
    z = np.abs(whole.params - truth)[told] / whole.std[told]
    assert z.max() <= 3.0, dict(zip(np.array(thumb.params.names)[told], z.round(1)))


def test_a_start_turned_far_along_the_conventions_does_not_lead_the_fit_astray():
    """The joint solve that starts it turned a link's markers and the base far (tests/models/reach.yaml): undone
    exactly (`on_conventions`), the fit comes within 2 posterior stds rms of the truth (measured 0.98). Undone
    linearly, the start's markers left their circle and the fit diverged: 109 stds, a marker 0.43 m off."""
    model, truth, data = far_turning_reach()
    whole = calibrate(model, data.markers, frames="all", times=data.times)
    assert posterior_distance(whole, truth) < 2.0
