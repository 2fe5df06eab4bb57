"""The simulated motion (sources/sim_motion.py): smooth, inside the limits and spanning them, qd and qdd consistent."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from artic_est.body.model import MarkerModel
from artic_est.sources import simulate

from conftest import CHAIN_FLOATING, assert_close

QD_RTOL = 1e-4  # qd against central differences of q at 2 kHz, relative to max |qd|
QDD_RTOL = 1e-2  # qdd against central differences of qd at 2 kHz (jerk jumps at reach ends)


@pytest.fixture
def model(model_path) -> MarkerModel:
    return MarkerModel.from_yaml(model_path)


@pytest.mark.parametrize("speed", [1.0, 3.0])
def test_motion_stays_inside_the_limits_and_spans_them(model, speed):
    _, truth = simulate(model, seconds=10.0, rate=200.0, speed=speed, seed=1)
    assert np.all(truth.q >= model.lower) and np.all(truth.q <= model.upper)
    for name in model.joint_names:
        joint = model.pin_model.joints[model.pin_model.getJointId(name)]
        if joint.nq == 1:
            lo, hi = model.lower[joint.idx_q], model.upper[joint.idx_q]
            values = truth.q[:, joint.idx_q]
            assert values.max() - values.min() > 0.4 * (hi - lo), name  # covers the range of motion
        else:  # continuous: unit (cos, sin)
            assert_close(np.linalg.norm(truth.q[:, joint.idx_q : joint.idx_q + 2], axis=1), 1.0, atol=1e-12)


def test_velocity_and_acceleration_match_finite_differences(model):
    rate = 2000.0
    _, truth = simulate(model, seconds=2.0, rate=rate, noise=0.0, speed=1.5, seed=3)
    dt = 1.0 / rate
    steps = [pin.difference(model.pin_model, truth.q[k - 1], truth.q[k + 1]) for k in range(1, len(truth.q) - 1)]
    fd_qd = np.array(steps) / (2 * dt)
    assert np.abs(fd_qd - truth.qd[1:-1]).max() < QD_RTOL * np.abs(truth.qd).max()
    fd_qdd = (truth.qd[2:] - truth.qd[:-2]) / (2 * dt)
    assert np.abs(fd_qdd - truth.qdd[1:-1]).max() < QDD_RTOL * np.abs(truth.qdd).max()
    assert np.abs(truth.qd).max() > 0.1  # it moves


def test_floating_base_moves_near_its_prior():
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    _, truth = simulate(model, seconds=5.0, rate=100.0)
    prior = model.neutral()
    offsets = truth.q[:, :3] - prior[:3]
    assert 0.005 < np.abs(offsets).max() <= 0.03 + 1e-12  # a few cm
    angles = [np.linalg.norm(pin.log3(pin.Quaternion(prior[3:7]).matrix().T @ pin.Quaternion(q[3:7]).matrix())) for q in truth.q]
    assert 0.05 < max(angles) < 0.6
    quat = truth.q[:, 3:7]
    assert_close(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    assert np.all(np.sum(quat[1:] * quat[:-1], axis=1) > 0)  # no sign flips
