"""What the markers can tell (identifiability.py): the prior-decided directions held in the filter's covariance, one per
finger on the whole hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.sources import simulate

from conftest import INDEX_FINGER
from hands import FINGERS, HAND
from subjects import scenario


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module", name="scenario")
def scenario_fixture(finger):
    return scenario(finger)


def test_covariance_keeps_only_what_the_markers_tell(scenario):
    """The index finger's two prior-decided directions carry no variance into the filter."""
    _, result, _, _ = scenario
    cov = result.model.param_covariance
    eigenvalues = np.linalg.eigvalsh(cov)
    assert np.sum(eigenvalues < 1e-12 * eigenvalues.max()) == 2
    assert np.min(eigenvalues) > -1e-12 * eigenvalues.max()


@pytest.fixture(scope="module")
def hand() -> MarkerModel:
    return MarkerModel.from_yaml(HAND)


def test_calibration_reports_each_distal_marker_about_its_joint(hand):
    """Regression: the five exact null directions (each distal marker rotated about its DIP / IP axis)
    are reported one per finger, as `check` lists them, not as arbitrary mixtures of the fingers."""
    data, _ = simulate(hand, seconds=3.0, rate=100.0, noise=0.003, seed=2)
    result = calibrate(hand, data.markers, frames=20)
    invisible = [d for d in result.directions if d.ratio < 1e-6]
    assert len(invisible) == 5, result.unidentified
    joints = {"thumb": "thumb_ip"} | {f: f"{f}_dip" for f in FINGERS}
    for finger, joint in joints.items():
        (direction,) = [d for d in invisible if d.parameters[0][0].startswith(f"{finger}_distal.")]
        assert {name for name, _ in direction.parameters} <= {f"{finger}_distal.x", f"{finger}_distal.z"}  # in the flexion plane
        assert direction.joints == (joint,)
        assert all(result.prior_decided[hand.params.index(name)] for name, _ in direction.parameters)
