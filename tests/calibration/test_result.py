"""What a calibration returns (result.py): its summary table, the calibrated model (estimates as values, the posterior as
priors), whose covariance carried into the filter widens its stds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import NOISE_FLOOR, calibrate, calibrated_model
from artic_est.calibration.subjects import perturbed_subject

from conftest import CHAIN, INDEX_FINGER, assert_close
from subjects import NOISE_M, recording, score


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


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


@pytest.fixture(scope="module")
def chain_result():
    """The chain (fixed base, lengths and offsets in m, the base rotation in rad) calibrated from 20 noisy frames."""
    model = MarkerModel.from_yaml(CHAIN)
    rng = np.random.default_rng(1)
    _, clean = recording(model, perturbed_subject(model, rng), 20, rng)
    return calibrate(model, clean + rng.normal(0.0, NOISE_M, clean.shape))


def test_summary_has_a_line_per_parameter_in_display_units_with_its_flags(chain_result):
    prm = chain_result.model.params
    held, bound = prm.index("j_cont.length"), prm.index("r1.x")
    covariance, at_bound = chain_result.covariance.copy(), np.zeros(len(prm.names), dtype=bool)
    covariance[held, held], at_bound[bound] = 0.0, True
    result = dataclasses.replace(chain_result, covariance=covariance, at_bound=at_bound, recording_frames=1234,
                                 warnings=["one warning", "another"])  # fmt: skip
    assert result.prior_decided.any() and not result.prior_decided.all() and result.unidentified
    lines = result.summary().splitlines()
    assert lines[0].split() == ["parameter", "initial", "calibrated", "±std", "unit", "flags"]
    for k, line in enumerate(lines[1 : 1 + len(prm.names)]):
        name, initial, value, std, unit, *flags = line.split()
        scale = 1000.0 if prm.units[k] == "m" else np.degrees(1.0)
        assert name == prm.names[k] and unit == {"m": "mm", "rad": "deg"}[prm.units[k]]
        assert_close([float(initial), float(value), float(std)], scale * np.array([result.initial[k], result.params[k], result.std[k]]),
                     atol=0.005 + 1e-9)  # fmt: skip
        expected = [f for f, on in (("held", k == held), ("prior-decided", result.prior_decided[k]), ("at bound", k == bound)) if on]
        assert " ".join(flags) == ", ".join(expected), line
    rest = lines[1 + len(prm.names) :]
    assert rest[0] == "" and rest[1].startswith(f"{len(result.frames)} frames, refined over all 1234 frames of the recording, cost")
    noise = dict(item.split() for item in rest[2].removeprefix("marker noise [mm]: ").split(", "))
    assert_close([float(noise[n]) for n in result.model.marker_names], 1000.0 * result.marker_std_m, atol=0.005 + 1e-9)
    assert rest[3].startswith("rms residual [mm]: ") and all(n in rest[3] for n in result.model.marker_names)
    assert rest[5 : 5 + len(result.unidentified)] == [f"  {d}" for d in result.unidentified]
    assert rest[-2:] == ["warning: one warning", "warning: another"]
    assert "refined" not in chain_result.summary()


def test_calibrated_model_carries_the_estimates_as_its_values_and_the_posterior_as_its_priors():
    """A fixed base: the prior becomes the estimated pose, its rotation std that of the rotation about the new prior
    (checked by sampling, the base turned 0.6 rad); a marker's std its offsets' largest; a noise at least NOISE_FLOOR
    of the configured one, the configured one where none was measured."""
    model = MarkerModel.from_yaml(CHAIN)
    rng = np.random.default_rng(3)
    n = len(model.p)
    p = model.p.copy()
    p[3:6] = [0.3, -0.2, 0.5]
    p[6:] += rng.normal(0.0, 0.002, n - 6)
    factor = rng.normal(0.0, 0.003, (n, n))
    covariance = factor @ factor.T
    covariance[3:6, 3:6] = np.diag([0.02, 0.05, 0.01]) ** 2 + 1e-4  # [rad²], correlated
    configured = np.array(model.marker_std)
    noise = np.array([0.1 * NOISE_FLOOR, np.nan, 2.0, 1.0, 1.5]) * configured
    calibrated = calibrated_model(model, p, covariance, marker_std=noise)
    assert_close(calibrated.base_pose().homogeneous, model.with_params(p).base_pose().homogeneous, atol=1e-12)
    assert not calibrated.p[3:6].any()
    rest = slice(model.params.segments.start, None)
    assert_close(calibrated.p[rest], p[rest], atol=0.0)
    prior, std = calibrated.config.base.prior, np.sqrt(np.diag(covariance))
    assert_close(prior.std_xyz, std[:3], atol=0.0)
    old = pin.rpy.rpyToMatrix(np.array(model.config.base.prior.rpy)) @ pin.exp3(p[3:6])
    new = pin.rpy.rpyToMatrix(np.array(prior.rpy))
    assert_close(new, old, atol=1e-12)
    draws = rng.normal(size=(20000, 3)) @ np.linalg.cholesky(covariance[3:6, 3:6]).T
    turned = np.array([pin.log3(new.T @ pin.rpy.rpyToMatrix(np.array(model.config.base.prior.rpy)) @ pin.exp3(p[3:6] + d)) for d in draws])
    assert_close(prior.std_rot, turned.std(axis=0), rtol=0.03)  # measured within 1.3 %
    assert np.max(np.abs(std[3:6] / turned.std(axis=0) - 1.0)) > 0.05  # the covariance of r itself would not be
    assert_close(calibrated.params.std[model.params.segments], std[model.params.segments], atol=0.0)
    assert_close([m.std for m in calibrated.config.markers], std[model.params.offsets].reshape(-1, 3).max(axis=1), atol=0.0)
    assert_close(calibrated.marker_std, [NOISE_FLOOR * configured[0], configured[1], *noise[2:]], atol=1e-15)
