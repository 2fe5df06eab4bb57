"""The whole hand (plugins/hand, urdf/hand.urdf): check, simulated tracking, the real glove (its Jacobians:
tests/body/test_model; its calibration: tests/calibration).

Bounds below were measured on these seeds and carry a margin; each names what it bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import track_recording, tracking_errors

from conftest import ROOT, assert_close
from hands import FINGERS, GLOVE, GLOVE_COUPLED, HAND, SETTLE_S, TRACKING_RMSE_DEG, dip_pip_gap, glove_calibrated, rmse_by_class

HAND_URDF = ROOT / "urdf" / "hand.urdf"
GLOVE_MARKERS = {"hand_top", "hand_left", "hand_right"} | {f"{f}_{k}" for f in FINGERS + ("thumb",) for k in ("middle", "tip")}

BASE_RMSE = (0.002, np.radians(2.0))  # [m], [rad] (measured at most 1.3 mm, 1.1 deg)


@pytest.fixture(scope="module")
def hand() -> MarkerModel:
    return MarkerModel.from_yaml(HAND)


# the model -------------------------------------------------------------------------------------


def test_hand_is_a_floating_26_dof_right_hand_with_18_markers(hand):
    assert hand.floating and hand.nv == 26 and hand.nq == 27 and len(hand.joint_names) == 20
    assert hand.n_markers == 18 and hand.config.base.link == "palm"
    q = hand.neutral()
    positions = dict(zip(hand.marker_names, hand.positions(q)))
    # right hand, palm frame x distal / y radial / z dorsal: thumb radial, little ulnar, markers dorsal
    assert positions["thumb_distal"][1] > positions["index_distal"][1] > positions["little_distal"][1]
    assert positions["middle_distal"][0] > positions["middle_intermediate"][0] > positions["middle_proximal"][0] > 0
    assert all(positions[name][2] > 0 for name in ("mc2_head", "mc5_head", "mc3_base"))  # on the back of the hand


def test_flexion_is_positive_palmar(hand):
    q = hand.neutral()
    before = hand.positions(q)[hand.marker_names.index("index_distal")]
    q[hand.pin_model.joints[hand.pin_model.getJointId("index_pip")].idx_q] = 1.0
    after = hand.positions(q)[hand.marker_names.index("index_distal")]
    assert after[2] < before[2] - 0.01  # the tip moves palmar (-z)


def test_urdf_alone_gives_the_dense_marker_set(hand):
    bare = MarkerModel.from_urdf(HAND_URDF)
    assert bare.marker_names == hand.marker_names
    assert [m.link for m in bare.config.markers] == [m.link for m in hand.config.markers]
    assert_close([m.offset for m in bare.config.markers], [m.offset for m in hand.config.markers], atol=1e-12)


def test_check_plugin_hand_reports_the_prior_decided_directions(capsys):
    assert main(["check", "--plugin", "hand"]) == 0
    out = capsys.readouterr().out
    assert "mode floating" in out and "nq 27, nv 26" in out
    decided = out.split("priors decide them")[1]
    # one marker on each distal phalanx: rotating it about the DIP (IP) axis is invisible
    for finger in FINGERS:
        assert f"{finger}_distal." in decided and f"{finger}_dip" in decided
    assert "thumb_distal." in decided and "thumb_ip" in decided


@pytest.mark.parametrize("path", [GLOVE, GLOVE_COUPLED], ids=["glove", "coupled"])
def test_glove_configs_map_the_13_real_markers(path):
    model = MarkerModel.from_yaml(path)
    assert set(model.marker_names) == GLOVE_MARKERS and model.nv == 26
    couplings = {(c.joint, c.follows) for c in model.config.couplings}
    expected = {(f"{f}_dip", f"{f}_pip") for f in FINGERS} if path == GLOVE_COUPLED else set()
    assert couplings == expected


# simulated whole-hand recordings ---------------------------------------------------------------


@pytest.fixture(scope="module")
def dense_track(hand):
    data, truth = simulate(hand, seconds=4.0, rate=240.0, noise=0.003, occlusion=0.1, seed=0)
    filtered, _ = track_recording(hand, data)
    errors = tracking_errors(hand, filtered, truth.time, truth.q)
    settled = filtered.time >= SETTLE_S
    return filtered, errors[settled], filtered.q_std[settled]


def test_whole_hand_tracking_within_bounds(hand, dense_track):
    _, errors, _ = dense_track
    rmse = rmse_by_class(hand, errors)
    for key, bound in TRACKING_RMSE_DEG.items():
        assert rmse[key] <= bound, f"{key}: {rmse[key]:.1f} deg > {bound} deg"
    base = np.sqrt(np.mean(errors[:, :6] ** 2, axis=0))
    assert base[:3].max() <= BASE_RMSE[0] and base[3:].max() <= BASE_RMSE[1]


def test_whole_hand_two_sigma_coverage(dense_track):
    _, errors, q_std = dense_track
    covered = np.abs(errors) <= 2 * q_std  # (K, nv)
    assert 0.85 <= covered.mean() <= 0.99  # over every coordinate (measured 0.93-0.96 on seeds 0-5)
    assert covered.mean(axis=0).min() >= 0.7  # each coordinate alone (measured >= 0.77)


def test_whole_hand_smoother_beats_the_filter(hand):
    data, truth = simulate(hand, seconds=2.0, rate=240.0, noise=0.003, occlusion=0.1, seed=1)
    filtered, smoothed = track_recording(hand, data, smooth=True)
    scores = []
    for track in (filtered, smoothed):
        errors = tracking_errors(hand, track, truth.time, truth.q)[track.time >= SETTLE_S]
        scores.append(np.sqrt(np.mean(errors[:, 6:] ** 2)))
    assert scores[1] < 0.8 * scores[0]  # measured 3.8 deg against 7.2 deg


# the real glove recording (an excerpt: 200 frames at 100 Hz, mm) --------------------------------


@pytest.fixture(scope="module", name="glove_calibrated")
def glove_calibrated_fixture():
    return glove_calibrated()


def test_glove_reads_the_real_excerpt(glove_calibrated):
    glove, data, _ = glove_calibrated
    assert data.markers.shape == (200, 13, 3) and data.rate == 100.0
    missing = np.isnan(data.markers[:, glove.marker_names.index("thumb_tip"), 0])
    assert np.array_equal(np.flatnonzero(missing), np.arange(86, 108))
    assert not np.isnan(np.delete(data.markers, glove.marker_names.index("thumb_tip"), axis=1)).any()


def _marker_rms(model: MarkerModel, track, markers: np.ndarray) -> np.ndarray:
    """RMS distance (M,) [m] between the tracked model's markers and the measured ones (visible samples)."""
    predicted = np.array([model.positions(q) for q in track.q])
    return np.sqrt(np.nanmean(np.sum((predicted - markers) ** 2, axis=2), axis=0))


def test_glove_tracking_on_the_real_excerpt_fits_every_marker(glove_calibrated):
    """Calibrated on 15 of the excerpt's frames, tracked over all 200.

    Per-marker RMS residual: <= 2 mm on the calibration frames (measured 0.7-1.3 mm), <= 6 mm
    tracked (measured 0.7-1.5 mm, little_tip 2.8-4.8 mm: late in the excerpt the filter holds
    little_pip on its -5.7 deg limit and flexes the DIP instead).
    """
    _, data, result = glove_calibrated
    assert result.rms_m.max() <= 0.002
    track, _ = track_recording(result.model, data)
    assert _marker_rms(result.model, track, data.markers).max() <= 0.006


def test_glove_coupling_pulls_dip_towards_two_thirds_of_pip(glove_calibrated):
    _, data, result = glove_calibrated
    coupled = MarkerModel.from_yaml(GLOVE_COUPLED).with_params(result.params)
    gaps = []
    for model in (result.model, coupled):
        track, _ = track_recording(model, data)
        assert _marker_rms(model, track, data.markers).max() <= 0.008
        gaps.append(dip_pip_gap(model, track.q))
    assert gaps[1] < gaps[0]
