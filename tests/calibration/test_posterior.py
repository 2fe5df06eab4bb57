"""The parameters' posterior (posterior.py): the reported std against the estimates' spread over noise draws."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate

from conftest import INDEX_FINGER
from subjects import NOISE_M, perturbed_truth, recording


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_spread_over_seeds_matches_reported_std(finger):
    """30 noise draws on the same 20 poses: the estimates' spread against the reported uncertainty.

    The posterior std includes the prior; with the truth fixed, the estimates spread by the
    frequentist sqrt(diag(C I C)) (C the posterior covariance, I the data's information, both
    reported), smaller where the prior still counts. That is checked within a factor 1.6, and the
    posterior std is never overconfident by more than 1.5. Prior-decided parameters are excluded:
    their estimates stay at the prior, there is no spread to compare.
    """
    rng = np.random.default_rng(10)
    truth = perturbed_truth(finger, rng)
    _, clean = recording(finger, truth, 20, rng)
    frames = np.arange(20)
    runs = [calibrate(finger, clean + np.random.default_rng(1000 + s).normal(0.0, NOISE_M, clean.shape), frames=frames) for s in range(30)]
    estimates = np.array([r.params for r in runs])
    posterior = np.sqrt(np.mean([r.std**2 for r in runs], axis=0))
    frequentist = np.sqrt(np.mean([np.diag(r.covariance @ r.information @ r.covariance) for r in runs], axis=0))
    prior_decided = np.any([r.prior_decided for r in runs], axis=0)
    checked = (finger.params.std > 0) & ~prior_decided
    assert checked.sum() >= 20 and np.all(checked[finger.params.segments]), "both phalanx lengths are told by 20 frames"
    spread = estimates.std(axis=0, ddof=1)
    names = np.array(finger.params.names)
    ratio = spread[checked] / frequentist[checked]
    # measured 0.82-1.51 (the middle and distal offsets highest); a 30-draw std is itself uncertain by ~13 %
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), dict(zip(names[checked], np.round(ratio, 2)))
    ratio = spread[checked] / posterior[checked]
    assert np.all(ratio < 1.5), dict(zip(names[checked], np.round(ratio, 2)))
