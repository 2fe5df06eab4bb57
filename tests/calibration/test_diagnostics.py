"""A calibration's diagnostics (diagnostics.py): a joint that barely moves, joints the markers cannot determine, the
residuals' noise level, each marker's noise; a joint's motion beyond its pose noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.diagnostics import _joint_motion, _joint_spans, _undetermined_joints
from artic_est.calibration.subjects import perturbed_subject
from artic_est.files.angles import write_calibrated_yaml
from artic_est.sources import simulate

from conftest import INDEX_FINGER, assert_close
from subjects import NOISE_M, recording, subject


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_barely_moving_joint_warns_and_keeps_the_prior(finger, tmp_path):
    rng = np.random.default_rng(3)
    truth = perturbed_subject(finger, rng)
    true_model = finger.with_params(truth)
    qs = np.array([true_model.random_configuration(rng, 0.05) for _ in range(30)])
    qs[:, finger.joint_tangent_index("pip_flex")] = 0.5  # the PIP never moves
    clean = np.array([true_model.positions(q) for q in qs])
    result = calibrate(finger, clean + rng.normal(0.0, NOISE_M, clean.shape))
    warned = [w for w in result.warnings if "pip_flex" in w]
    assert len(warned) == 1 and "moves only" in warned[0]
    assert result.joint_motion[finger.joint_names.index("pip_flex")] < np.radians(10)
    # the length the PIP's motion would tell stays much closer to its prior than with a moving PIP
    k = finger.params.index("pip_flex.length")
    _, moving_markers = recording(finger, truth, 30, rng)
    moving = calibrate(finger, moving_markers + rng.normal(0.0, NOISE_M, moving_markers.shape))
    assert not any("pip_flex" in w for w in moving.warnings)
    assert result.std[k] > 1.5 * moving.std[k] and result.std[k] > 0.4 * finger.params.std[k]
    path = tmp_path / "calib.yaml"
    write_calibrated_yaml(path, result, finger.config)
    assert warned[0] in yaml.safe_load(path.read_text())["calibration"]["warnings"]


def test_joints_the_markers_cannot_determine_get_one_line_not_a_motion_warning(finger):
    """The distal marker held 2 mm from the DIP axis: one frame cannot tell the DIP angle (std far above its range).

    That joint gets the grouped line, not "moves only ... beyond its pose noise" (its motion is
    there, the markers just cannot see it frame by frame); the other joints move and get nothing.
    """
    config = finger.config
    near = dataclasses.replace(config.markers[-1], offset=(0.002, 0.0, 0.002), std=0.0)
    assert near.name == "m7"
    model = MarkerModel(dataclasses.replace(config, markers=config.markers[:-1] + (near,)))
    rng = np.random.default_rng(14)
    truth = perturbed_subject(model, rng)
    truth[-3:] = near.offset
    _, clean = recording(model, truth, 30, rng)
    result = calibrate(model, clean + rng.normal(0.0, NOISE_M, clean.shape))
    assert result.undetermined == ("dip_flex",)
    assert len(result.warnings) == 1, result.warnings
    line = result.warnings[0]
    assert line.startswith("joints not determined frame by frame by the markers") and line.count("dip_flex") == 1
    assert "moves only" not in line and "left to the priors" in line


def test_residuals_off_the_configured_noise_are_reported_and_set_the_pose_noise(finger):
    """1 mm of noise against a configured 3 mm: the residuals say so, and the motion checks use the data's level.

    At the configured level the poses' noise would hide part of the motion; at the residuals' level
    every joint is seen to move about as much as the truth does.
    """
    rng = np.random.default_rng(15)
    truth = perturbed_subject(finger, rng)
    qs, clean = recording(finger, truth, 30, rng)
    result = calibrate(finger, clean + rng.normal(0.0, 0.001, clean.shape), frames=np.arange(30))
    assert 0.25 < result.noise_ratio < 0.45
    assert len(result.warnings) == 1 and f"{result.noise_ratio:.2f} x the configured noise" in result.warnings[0]
    true_motion = np.sqrt(12.0) * np.array([finger.joint_values(q) for q in qs]).std(axis=0, ddof=1)
    assert np.all(np.abs(result.joint_motion - true_motion) < 0.25 * true_motion)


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


def test_joint_motion_is_the_spread_beyond_the_pose_noise(finger):
    """Poses spread uniformly over 90 % of the limits move each joint by about that much; poses that are noise alone
    about one point move nothing once their noise is given (3.5 std of it without)."""
    rng = np.random.default_rng(21)
    spans = _joint_spans(finger)
    spread = np.array([finger.random_configuration(rng, 0.05) for _ in range(400)])
    assert np.all(np.abs(_joint_motion(finger, spread, np.zeros(finger.nv)) - 0.9 * spans) < 0.05 * spans)
    middle = 0.5 * (finger.lower + finger.upper)
    noise_rad = 0.05
    still = np.array([finger.integrate(middle, rng.normal(0.0, noise_rad, finger.nv)) for _ in range(400)])
    assert np.all(_joint_motion(finger, still, np.full(finger.nv, noise_rad**2)) == 0.0)
    assert_close(_joint_motion(finger, still, np.zeros(finger.nv)), np.sqrt(12.0) * noise_rad, rtol=0.1)
    assert _undetermined_joints(finger, np.full(finger.nv, noise_rad**2)).tolist() == [False] * finger.nv
    assert _undetermined_joints(finger, (spans / np.sqrt(12.0)) ** 2).all()  # as wide as a uniform spread over the limits
