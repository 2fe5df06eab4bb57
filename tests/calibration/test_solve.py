"""The joint solve (solve.py): robust losses resist outliers and change nothing without them; their weights the slope of
their cost."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.solve import ROBUST_LOSSES, _robust_cost, _robust_weights
from artic_est.calibration.subjects import perturbed_subject

from conftest import INDEX_FINGER, assert_close
from subjects import NOISE_M, recording


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_robust_loss_resists_outliers(finger):
    rng = np.random.default_rng(102)
    truth = perturbed_subject(finger, rng)
    _, clean = recording(finger, truth, 40, rng)
    noisy = clean + rng.normal(0.0, NOISE_M, clean.shape)
    frames = np.arange(40)
    reference = calibrate(finger, noisy, frames=frames)
    corrupted = noisy.copy()
    thrown = rng.random(noisy.shape[:2]) < 0.02  # 2 % of the marker samples thrown 2-4 cm
    direction = rng.normal(size=noisy.shape)
    direction /= np.linalg.norm(direction, axis=2, keepdims=True)
    corrupted[thrown] += (direction * rng.uniform(0.02, 0.04, noisy.shape[:2])[..., None])[thrown]
    assert thrown.sum() >= 4
    lengths = finger.params.segments
    for loss in ("huber", "soft_l1", "cauchy"):
        robust = calibrate(finger, corrupted, frames=frames, robust=loss)
        moved = np.abs(robust.params[lengths] - reference.params[lengths]) / reference.std[lengths]
        assert np.all(moved < 1.0), (loss, moved)
        assert np.all(robust.weights[thrown] < 0.6), "the thrown samples are down-weighted"
    plain = calibrate(finger, corrupted, frames=frames)
    assert np.max(np.abs(plain.params[lengths] - reference.params[lengths]) / reference.std[lengths]) > np.max(moved)


def test_robust_loss_changes_nothing_without_outliers(finger):
    rng = np.random.default_rng(4)
    truth = perturbed_subject(finger, rng)
    _, clean = recording(finger, truth, 20, rng)
    noisy = clean + rng.normal(0.0, NOISE_M, clean.shape)
    plain = calibrate(finger, noisy, frames=np.arange(20))
    robust = calibrate(finger, noisy, frames=np.arange(20), robust="huber", robust_scale_m=0.05)
    assert_close(robust.params, plain.params, atol=2e-4)
    assert np.all(robust.weights[robust.weights > 0] == 1.0)


@pytest.mark.parametrize("loss", ROBUST_LOSSES)
def test_robust_weights_are_the_slope_of_the_robust_cost(loss):
    """IRLS' fixed point is the robust cost's minimum only if each weight is ρ'(s): checked against central differences
    of `_robust_cost` in s = |r|² / c², on both sides of the scale; far below it the cost is least squares'."""
    scale_m, direction = 0.01, np.array([2.0, -1.0, 2.0]) / 3.0
    inv_sigma = np.array([1.0 / scale_m])  # so the cost is 1/2 ρ(s)

    def cost(s: float) -> float:
        return _robust_cost(loss, (np.sqrt(s) * scale_m * direction)[None], inv_sigma, np.array([scale_m]))

    for s in (0.1, 0.9, 1.1, 4.0, 25.0):
        slope = (cost(s + 1e-6) - cost(s - 1e-6)) / 2e-6
        weight = _robust_weights(loss, (np.sqrt(s) * scale_m * direction)[None], np.array([scale_m]))
        assert_close(weight, [2.0 * slope], atol=1e-8)
    assert np.all(np.diff([_robust_weights(loss, np.array([[r, 0.0, 0.0]]), np.array([scale_m]))[0] for r in (0.02, 0.05, 0.1)]) < 0)
    residuals = np.random.default_rng(1).normal(0.0, 1e-5, (6, 3))  # 1000 x below the scale
    inv_sigma = np.full(6, 1.0 / NOISE_M)
    assert_close(_robust_cost(loss, residuals, inv_sigma, np.ones(6)), _robust_cost(None, residuals, inv_sigma, np.ones(6)), rtol=1e-6)
