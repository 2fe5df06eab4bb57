"""A fixed base's prior (base_prior.py): re-centred where a recording in the capture frame puts it (through `calibrate` and
alone), kept when tight and meant."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.base_prior import _base_prior_from_data
from artic_est.sources import simulate

from conftest import assert_close


def test_a_recording_in_the_capture_frame_recentres_the_base_prior():
    """Real recordings come in the lab's frame: a base prior at the URDF origin cannot be meant."""
    finger = MarkerModel.from_plugin("index_finger")
    data, _ = simulate(finger, seconds=4.0, rate=120.0, occlusion=0.1, seed=3)
    lab_rot = pin.rpy.rpyToMatrix(np.array([0.3, -0.5, 1.6]))
    lab_pos = np.array([0.8, -0.4, 1.1])
    result = calibrate(finger, data.markers @ lab_rot.T + lab_pos)
    assert any(w.startswith("base.prior: the markers put the base") for w in result.warnings)
    base = result.model.base_pose()
    assert np.linalg.norm(base.translation - lab_pos) < 0.02
    turn = np.abs(pin.log3(lab_rot.T @ base.rotation))  # local rotation error; about z the prior decides (abduction)
    assert np.all(turn < 3 * result.std[3:6]) and np.degrees(np.linalg.norm(turn)) < 30.0
    assert np.all(result.rms_m < 0.008)
    plain = calibrate(finger, data.markers)
    assert not any(w.startswith("base.prior") for w in plain.warnings)
    whole = calibrate(finger, data.markers @ lab_rot.T + lab_pos, frames="all", times=data.times)  # the fit in the re-centred prior
    assert any(w.startswith("base.prior: the markers put the base") for w in whole.warnings)
    assert np.linalg.norm(whole.model.base_pose().translation - lab_pos) < 0.01
    assert np.degrees(np.linalg.norm(pin.log3(lab_rot.T @ whole.model.base_pose().rotation))) < 30.0
    assert isinstance(whole.solver_s, float) and whole.solver_s > 0


def test_calibrating_a_calibrated_model_keeps_its_tight_base_prior():
    """A calibrated model's base prior is tight (sub-mm): a floating alignment many of its stds away does not re-centre it.

    The aligned root is weakly told about the finger's axis; the markers fit with the base at the prior, so it is meant."""
    finger = MarkerModel.from_plugin("index_finger")
    first, _ = simulate(finger, seconds=6.0, rate=120.0, occlusion=0.1, seed=1)
    calibrated = calibrate(finger, first.markers, frames=200).model
    second, _ = simulate(finger, seconds=6.0, rate=120.0, occlusion=0.1, seed=11)
    again = calibrate(calibrated, second.markers, frames=200)
    assert not any(w.startswith("base.prior") for w in again.warnings)
    assert np.linalg.norm(again.model.base_pose().translation - calibrated.base_pose().translation) < 0.005


def test_a_fixed_base_far_from_its_prior_is_recentred_with_its_stds_kept():
    """`_base_prior_from_data` alone: markers moved 1.4 m and turned 1.7 rad away re-centre the prior (the base's p its
    mean, rotation 0), its stds and every other parameter kept, the input model unchanged; at the prior, nothing moves."""
    finger = MarkerModel.from_plugin("index_finger")
    before, prior = finger.p.copy(), finger.config.base.prior
    data, _ = simulate(finger, seconds=2.0, rate=60.0, occlusion=0.1, seed=3)
    lab_rot, lab_pos = pin.rpy.rpyToMatrix(np.array([0.3, -0.5, 1.6])), np.array([0.8, -0.4, 1.1])
    moved, warning = _base_prior_from_data(finger, data.markers @ lab_rot.T + lab_pos)
    assert warning is not None and warning.startswith("base.prior: the markers put the base") and "\n" not in warning
    centred = moved.config.base.prior
    assert (centred.std_xyz, centred.std_rot) == (prior.std_xyz, prior.std_rot)
    assert_close(moved.p[:3], centred.xyz, atol=0.0)
    assert not moved.p[3:6].any()
    assert_close(moved.p[6:], finger.p[6:], atol=0.0)
    base = moved.base_pose()
    assert np.linalg.norm(base.translation - lab_pos) < 0.025  # measured 19 mm: the root is weakly told along the finger
    assert np.degrees(np.linalg.norm(pin.log3(lab_rot.T @ base.rotation))) < 30.0  # measured 21 deg, about the finger's axis
    assert_close(finger.p, before, atol=0.0)
    assert finger.config.base.prior == prior
    kept, none = _base_prior_from_data(finger, data.markers)
    assert none is None and kept is not finger and kept.config.base.prior == prior
    assert_close(kept.p, finger.p, atol=0.0)
