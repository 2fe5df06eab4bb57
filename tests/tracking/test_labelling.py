"""Unlabelled markers labelled by the filter: shuffled points, strays and swaps, a recording in any column order, the real glove."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import TrackingError
from artic_est.sources.base import MarkerData
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.labelling import LabellingFilter, label_recording

from conftest import INDEX_FINGER, ROOT
from tracks import shuffled


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def joint_rmse(model: MarkerModel, qs: np.ndarray, truth_q: np.ndarray) -> np.ndarray:
    errors = np.array([model.difference(t, q) for t, q in zip(truth_q, qs)])
    return np.sqrt(np.mean(errors**2, axis=0))


def test_shuffled_points_with_strays_track_as_well_as_labels(finger: MarkerModel) -> None:
    """Labels dropped, points shuffled every frame, 2 strays per frame: RMSE within 1.1x the labelled run."""
    rng = np.random.default_rng(1)
    data, truth = simulate(finger, seconds=3.0, rate=480, noise=0.003, occlusion=0.1, seed=3)
    labelled = JerkEKF(finger)
    base = np.array([labelled.step(t, f).q for t, f in data])
    labeller = LabellingFilter(JerkEKF(finger))
    qs, wrong, visible, started = [], 0, 0, None
    for t, frame in data:
        points, owner = shuffled(frame, rng, strays=2)
        qs.append(labeller.step(t, points).q)
        if not labeller.ekf.initialized:
            continue  # the start waits for a labelling it is sure of
        started = t if started is None else started
        for i in range(finger.n_markers):
            if i in owner:
                visible += 1
                k = labeller.marker_point[i]
                wrong += k < 0 or owner[k] != i
    assert started is not None and started <= 0.3
    assert wrong / visible < 0.02
    after = data.times >= started + 0.2  # both settled
    assert np.all(joint_rmse(finger, np.array(qs)[after], truth.q[after]) <= 1.1 * joint_rmse(finger, base[after], truth.q[after]))
    counts = labeller.counts
    assert counts.frames == len(data) and counts.searches >= 1
    assert counts.unassigned >= 0.9 * 2 * len(data)  # the strays are left out
    assert "left out" in counts.summary()


def test_a_label_swap_becomes_a_re_match(finger: MarkerModel) -> None:
    data, truth = simulate(finger, seconds=3.0, rate=480, noise=0.003, occlusion=0.05, swaps=3.0, seed=4)
    assert truth.n_swaps > 0
    plain = JerkEKF(finger)
    plain_q = np.array([plain.step(t, f).q for t, f in data])
    relabelled, counts = label_recording(finger, data, hint=True)
    tracker = JerkEKF(finger)
    qs = np.array([tracker.step(t, f).q for t, f in relabelled])
    assert counts.relabelled > 0
    owner = np.tile(np.arange(finger.n_markers), (len(data), 1))
    for first, end, i, j in truth.swaps:
        owner[first:end, [i, j]] = owner[first:end, [j, i]]
    clean = np.take_along_axis(data.markers, np.argsort(owner, axis=1)[:, :, None], axis=1)
    seen = ~np.isnan(clean[:, :, 0]) & ~np.isnan(relabelled.markers[:, :, 0])
    assert np.mean(np.all(relabelled.markers[seen] == clean[seen], axis=1)) > 0.99
    assert np.max(joint_rmse(finger, qs, truth.q)) < np.max(joint_rmse(finger, plain_q, truth.q))


def test_unlabelled_recording_in_any_column_order_is_labelled(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=1.0, rate=240, noise=0.002, occlusion=0.1, seed=6)
    order = np.random.default_rng(6).permutation(finger.n_markers)
    anonymous = MarkerData(data.times, data.markers[:, order], tuple(f"p{k}" for k in range(finger.n_markers)), data.rate)
    labelled, counts = label_recording(finger, anonymous)
    agree = np.all(labelled.markers == data.markers, axis=2) | np.isnan(data.markers[:, :, 0])
    assert agree.mean() > 0.99
    assert labelled.labels == finger.marker_names and counts.searches >= 1


def test_bad_frames_are_refused(finger: MarkerModel) -> None:
    labeller = LabellingFilter(JerkEKF(finger))
    frame = finger.positions(finger.neutral())
    bad = frame.copy()
    bad[0, 0] = np.inf
    with pytest.raises(TrackingError, match="inf"):
        labeller.step(0.0, bad)
    labeller.step(0.0, frame)
    with pytest.raises(TrackingError, match="inf"):
        labeller.step(0.01, bad)
    with pytest.raises(TrackingError, match="needs 7"):
        LabellingFilter(JerkEKF(finger), hint=True).step(0.0, frame[:5])


REAL = ROOT.parent / "shared" / "data" / "real" / "qualisys_glove_grasp.tsv"


@pytest.mark.timeout(240)
@pytest.mark.skipif(not REAL.exists(), reason="the real glove recording is in ../shared/data/real")
def test_the_real_glove_unlabelled_with_its_8_other_points_is_labelled_as_qualisys_did() -> None:
    """All 21 points of the real Qualisys recording, labels ignored (elbow, shoulder, back and pillow markers are
    strays here), on the model calibrated from the labelled frames: the filter's labels agree with Qualisys's."""
    from artic_est.calibration import calibrate
    from artic_est.sources.files import read_markers
    from artic_est.tracking.recording import tune_jerk_psd

    glove = MarkerModel.from_yaml(ROOT / "plugins" / "hand" / "glove.yaml")
    raw = read_markers(REAL)
    labelled = raw.matched(glove.marker_names)
    model, _ = tune_jerk_psd(calibrate(glove, labelled.markers, frames=50, times=labelled.times).model, labelled.head(20.0))
    relabelled, counts = label_recording(model, raw)
    seen = ~np.isnan(labelled.markers[:, :, 0])
    agree = np.all(relabelled.markers == labelled.markers, axis=2) & seen
    wrong = ~np.isnan(relabelled.markers[:, :, 0]) & ~np.all(relabelled.markers == labelled.markers, axis=2)
    assert agree.sum() / seen.sum() > 0.95, (agree.sum() / seen.sum(), counts.summary())
    assert wrong.sum() / seen.sum() < 0.001
    assert counts.searches >= 2  # the start and the markers recaptured after the gate lost them
