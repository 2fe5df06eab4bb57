"""The joint solve (solve.py): robust losses resist outliers and change nothing without them."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate

from conftest import INDEX_FINGER, assert_close
from subjects import NOISE_M, perturbed_truth, recording


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_robust_loss_resists_outliers(finger):
    rng = np.random.default_rng(102)
    truth = perturbed_truth(finger, rng)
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
    truth = perturbed_truth(finger, rng)
    _, clean = recording(finger, truth, 20, rng)
    noisy = clean + rng.normal(0.0, NOISE_M, clean.shape)
    plain = calibrate(finger, noisy, frames=np.arange(20))
    robust = calibrate(finger, noisy, frames=np.arange(20), robust="huber", robust_scale_m=0.05)
    assert_close(robust.params, plain.params, atol=2e-4)
    assert np.all(robust.weights[robust.weights > 0] == 1.0)
