"""What a calibration returns (result.py): the calibrated model's covariance carried into the filter widens its stds."""

from __future__ import annotations

import pytest

from artic_est.body.model import MarkerModel

from conftest import INDEX_FINGER
from subjects import scenario, score


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module", name="scenario")
def scenario_fixture(finger):
    return scenario(finger)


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
