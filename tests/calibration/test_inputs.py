"""The calibration's input (inputs.py): bad markers and frames refused in one line (through `calibrate` and alone), the
frames chosen to span the motion, given frames seeded."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.inputs import _check_markers, _frame_indices
from artic_est.calibration.poses import min_visible_markers, seed_poses
from artic_est.errors import CalibrationError

from conftest import INDEX_FINGER, assert_close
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


def one_marker_frame(finger: MarkerModel, frames: int = 6) -> np.ndarray:
    """Noise-free markers (frames, M, 3) [m] of spread poses; frame 3 sees no marker, frame 4 only the first."""
    _, clean = recording(finger, finger.p, frames, np.random.default_rng(20))
    clean[3] = np.nan
    clean[4, 1:] = np.nan
    return clean


@pytest.mark.parametrize(
    ("markers", "says"),
    [
        ([[["a", "b", "c"]]], "markers: not an array of numbers; give positions (T, M, 3) in m"),
        (np.zeros((0, 7, 3)), "markers: no frames; give a recording"),
        (np.zeros((4, 7)), "markers: shape (4, 7) is not (T, M=7, 3)"),
    ],
    ids=["not numbers", "no frames", "two axes"],
)
def test_a_bad_marker_array_is_refused_in_one_line(finger, markers, says):
    with pytest.raises(CalibrationError) as err:
        _check_markers(finger, markers)
    assert str(err.value).startswith(says) and "\n" not in str(err.value)


def test_a_good_marker_array_comes_back_as_floats_with_its_gaps(finger):
    clean = one_marker_frame(finger)
    checked = _check_markers(finger, clean.tolist())
    assert checked.dtype == np.float64 and checked.shape == clean.shape
    assert_close(np.nan_to_num(checked, nan=-1.0), np.nan_to_num(clean, nan=-1.0), atol=0.0)


@pytest.mark.parametrize(
    ("frames", "says"),
    [
        ("many", "frames: 'many' is not a frame count; give a number, 'all'"),
        (-3, "frames: -3 is not a frame count; give 1 or more"),
        ([], "frames: give None, a frame count, or a non-empty list of frame indices"),
        ([[0, 1]], "frames: give None, a frame count, or a non-empty list of frame indices"),
        ([0.5, 1.0], "frames: give None, a frame count, or a non-empty list of frame indices"),
        ([0, -1], "frames: index -1 is outside the recording's 6 frames (0..5)"),
        ([1, 2, 1], "frames: an index is listed twice"),
        ([0, 3], "frames: frame 3 sees no marker; drop it from the list"),
    ],
    ids=["a word", "negative", "empty", "two axes", "not integers", "negative index", "twice", "blind frame"],
)
def test_bad_frames_are_refused_in_one_line(finger, frames, says):
    with pytest.raises(CalibrationError) as err:
        _frame_indices(finger, one_marker_frame(finger), frames, None)
    assert str(err.value).startswith(says) and "\n" not in str(err.value)


def test_the_frames_asked_for_get_their_own_seeds(finger):
    """Indices: those frames in the order given, each seeded by IK; "all": every frame that sees enough markers to tell its pose."""
    markers = one_marker_frame(finger)
    indices, seeds = _frame_indices(finger, markers, [5, 0, 2], None)
    assert indices.tolist() == [5, 0, 2] and indices.dtype == np.int64
    assert_close(seeds, seed_poses(finger, markers[[5, 0, 2]]), atol=0.0)
    calls = []
    indices, seeds = _frame_indices(finger, markers, "all", lambda *call: calls.append(call))
    assert indices.tolist() == [0, 1, 2, 5] and seeds.shape == (4, finger.nq) and calls == [("seeding poses", 0, 1)]
    blind = np.full_like(markers, np.nan)
    blind[:, : min_visible_markers(finger) - 1] = markers[0, : min_visible_markers(finger) - 1]
    with pytest.raises(CalibrationError, match=f"no frame sees {min_visible_markers(finger)} or more markers"):
        _frame_indices(finger, blind, "all", None)
