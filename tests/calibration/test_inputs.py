"""The calibration's input (inputs.py): bad markers and frames refused in one line, the frames chosen to span the motion."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.errors import CalibrationError

from conftest import INDEX_FINGER
from subjects import NOISE_M, recording


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_bad_input_messages(finger):
    rng = np.random.default_rng(10)
    _, clean = recording(finger, finger.p, 10, rng)
    with pytest.raises(CalibrationError, match=r"shape \(10, 6, 3\) is not \(T, M=7, 3\)"):
        calibrate(finger, clean[:, :6])
    bad = clean.copy()
    bad[3, 2, 1] = np.inf
    with pytest.raises(CalibrationError, match="contains inf; write NaN"):
        calibrate(finger, bad)
    with pytest.raises(CalibrationError, match="every marker is missing in every frame"):
        calibrate(finger, np.full_like(clean, np.nan))
    unseen = clean.copy()
    unseen[:, 4] = np.nan
    with pytest.raises(CalibrationError, match=r"model marker\(s\) \['m5'\] have no data in any frame"):
        calibrate(finger, unseen)
    with pytest.raises(CalibrationError, match=r"1 usable frame\(s\) give 21 marker coordinates for 33 unknowns"):
        calibrate(finger, clean[:1])
    sparse = np.full_like(clean, np.nan)
    for i in range(10):
        sparse[i, i % 7] = clean[i, i % 7]  # one marker a frame: no frame can tell its pose
    with pytest.raises(CalibrationError, match="no frame sees 2 or more of the 7 markers"):
        calibrate(finger, sparse)
    with pytest.raises(CalibrationError, match="robust: 'tukey' is not a robust loss"):
        calibrate(finger, clean, robust="tukey")
    with pytest.raises(CalibrationError, match="index 12 is outside the recording's 10 frames"):
        calibrate(finger, clean, frames=[0, 12])
    with pytest.raises(CalibrationError, match="0 is not a frame count"):
        calibrate(finger, clean, frames=0)


def test_frame_selection_spans_the_motion_not_the_first_frames(finger):
    rng = np.random.default_rng(6)
    rest = finger.random_configuration(rng, 0.2)
    qs = np.array([rest] * 150 + [finger.random_configuration(rng, 0.05) for _ in range(150)])
    markers = np.array([finger.positions(q) for q in qs]) + rng.normal(0.0, NOISE_M, (300, finger.n_markers, 3))
    markers[200:210, 0] = np.nan  # a few frames miss a marker: not chosen while complete ones are left
    result = calibrate(finger, markers, frames=20)
    assert len(result.frames) == 20 and np.all(np.diff(result.frames) > 0)
    assert np.count_nonzero(result.frames < 150) <= 2, "the resting start is one pose, not twenty"
    assert not np.isin(result.frames, np.arange(200, 210)).any()
