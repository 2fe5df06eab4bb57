"""The calibration's uncertainty in the filter: consider / refine on a recording, the whole-recording fit, the calibrated
YAML's covariance (ParameterEKF's own steps: tests/tracking/test_parameter_ekf.py)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.identifiability import DEFAULT_THRESHOLD, frame_information, told_part
from artic_est.calibration.recording import fit_recording
from artic_est.calibration.recording_passes import _run
from artic_est.errors import CalibrationError, ConfigError
from artic_est.files.angles import write_calibrated_yaml
from artic_est.sources import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import track_recording, tracking_errors, tune_jerk_psd

from conftest import INDEX_FINGER, assert_close


def subject(model: MarkerModel, seed: int = 3) -> np.ndarray:
    """A finger 12 % longer than the config, offsets ~3 mm off, the base a few mm off — in what markers can tell.

    The directions the markers cannot tell (`check` names them) are conventions of the config (the
    zero pose): a subject differing there is the same subject with other zero angles, so the
    difference is taken out of them (whitened by the prior, as calibration sees it).
    """
    rng = np.random.default_rng(seed)
    prm = model.params
    delta = np.zeros(len(model.p))
    delta[prm.segments] = 0.12 * model.p[prm.segments]
    delta[prm.offsets] = rng.normal(0.0, 0.003, prm.offsets.stop - prm.offsets.start)
    delta[0:3] = rng.normal(0.0, 0.004, 3)
    return model.p + told_part(model, delta)


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module")
def scenario(finger):
    """Calibrated from 200 frames of one recording; a different recording to track, with its truth."""
    truth = subject(finger)
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=11, params=truth)
    result = calibrate(finger, rom.markers, frames=200)
    trial, trial_truth = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=12, params=truth)
    return truth, result, trial, trial_truth


def score(model: MarkerModel, data, truth, **options) -> tuple[np.ndarray, np.ndarray]:
    """RMSE (nv,) [rad] and 2σ coverage (nv,) after 0.5 s, the jerk model tuned as `track` does."""
    tuned, _ = tune_jerk_psd(model, data)
    track, _ = track_recording(tuned, data, **options)
    errors = tracking_errors(tuned, track, truth.time, truth.q)[240:]
    return np.sqrt(np.mean(errors**2, axis=0)), np.mean(np.abs(errors) <= 2.0 * track.q_std[240:], axis=0)


def test_consider_widens_the_stds_towards_the_calibrations_error(scenario):
    """Carrying the calibration's covariance: more coverage than the filter that takes the model as exact.

    (Measured here: the plain filter's 2σ coverage falls to ~0.5 on some joint; carried, the
    coverage rises but not yet to 0.85 on every joint: see README "The calibration's uncertainty in the filter".)
    """
    _, result, trial, trial_truth = scenario
    _, plain = score(result.model, trial, trial_truth, consider=False)
    _, carried = score(result.model, trial, trial_truth, consider=True)
    assert plain.min() < 0.85  # the calibration's error as a bias the filter's σ leaves out
    assert carried.mean() > plain.mean() + 0.05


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


def test_calibration_reports_its_starting_values_and_the_markers_noise(finger):
    truth = subject(finger)
    noise = np.array([0.002, 0.002, 0.004, 0.004, 0.002, 0.004, 0.003])
    data, _ = simulate(finger, seconds=4.0, rate=480.0, noise=0.0, seed=5, params=truth)
    rng = np.random.default_rng(6)
    markers = data.markers + rng.normal(0.0, 1.0, data.markers.shape) * noise[None, :, None]
    result = calibrate(finger, markers, frames=200)
    assert_close(result.initial, finger.p, atol=0.0)  # not the calibrated values
    assert np.max(np.abs(result.params - result.initial)) > 1e-3
    assert_close(result.marker_std_m, noise, rtol=0.35)  # measured within 6-31 %
    assert_close(result.model.marker_std, np.maximum(result.marker_std_m, 0.5 * 0.003), rtol=1e-12)


def test_covariance_keeps_only_what_the_markers_tell(scenario):
    """The index finger's two prior-decided directions carry no variance into the filter."""
    _, result, _, _ = scenario
    cov = result.model.param_covariance
    eigenvalues = np.linalg.eigvalsh(cov)
    assert np.sum(eigenvalues < 1e-12 * eigenvalues.max()) == 2
    assert np.min(eigenvalues) > -1e-12 * eigenvalues.max()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["covariance"][0].__setitem__(1, c["covariance"][0][1] + 1e-3), "not symmetric"),
        (lambda c: c["covariance"].__setitem__(0, [-1.0] + c["covariance"][0][1:]), "not positive semi-definite"),
        (lambda c: c["covariance"].pop(), "list of rows"),
        (lambda c: c["parameter_names"].__setitem__(0, "pip_flex.lenght"), "not a parameter of this model"),
        (lambda c: c.pop("parameter_names"), "calibration.parameter_names"),
    ],
    ids=["asymmetric", "indefinite", "wrong shape", "unknown name", "no names"],
)
def test_a_bad_covariance_is_refused_in_one_line(scenario, finger, tmp_path, edit, message):
    _, result, _, _ = scenario
    path = tmp_path / "calib.yaml"
    write_calibrated_yaml(path, result, finger.config)
    data = yaml.safe_load(path.read_text())
    edit(data["calibration"])
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        MarkerModel.from_yaml(path)
    text = str(err.value)
    assert message in text and str(path) in text and "\n" not in text


def test_whole_recording_calibration_is_near_its_floor(finger):
    """frames="all" with times: the filter-likelihood fit of every frame, started from the joint solve on 200.

    Every identifiable length and offset within 2.5x (measured 2.3x, the proximal markers along the
    finger; the rest <= 1.1x) the per-frame Cramér-Rao floor of all the frames."""
    truth = subject(finger)
    data, truth_run = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=1, params=truth)
    whole = calibrate(finger, data.markers, frames="all", times=data.times)
    assert whole.recording_frames == len(data)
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


def test_refine_on_the_tracked_recording_rescues_a_20_frame_calibration(finger):
    """20 frames calibrate a subject 12 % off only roughly (here 2-6x the true model's RMSE); `track --refine`
    (the filter-likelihood fit on the tracked recording, the calibration's posterior its prior) brings
    every joint near the true model's accuracy with an honest σ (the benchmark, on 20 s: 1.0-1.3x)."""
    truth = subject(finger)
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=31, params=truth)
    result = calibrate(finger, rom.markers, frames=20)
    trial, trial_truth = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=32, params=truth)
    ideal, _ = score(finger.with_params(truth), trial, trial_truth)
    rough, _ = score(result.model, trial, trial_truth)
    refined, coverage = score(result.model, trial, trial_truth, refine=True)
    assert np.max(rough / ideal) > 2.0  # what 20 frames leave (measured 1.9-5.5x)
    assert np.all(refined <= 2.0 * ideal + np.radians(0.2)), np.degrees([refined, ideal, rough])  # measured 1.0-1.8x on 6 s
    assert np.all(refined <= 0.6 * rough), np.degrees([refined, rough])
    assert np.all((coverage >= 0.8) & (coverage <= 0.995)), coverage  # measured 0.83-0.92 on 6 s
