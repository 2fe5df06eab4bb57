"""The whole hand (plugins/hand, urdf/hand.urdf): Jacobians, check, simulated tracking and calibration, the real glove.

Bounds below were measured on these seeds and carry a margin; each names what it bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.cli import main
from artic_est.sources import read_markers
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import track_recording, tracking_errors

from conftest import ROOT, assert_close

HAND = ROOT / "plugins" / "hand" / "model.yaml"
GLOVE = ROOT / "plugins" / "hand" / "glove.yaml"
GLOVE_COUPLED = ROOT / "plugins" / "hand" / "glove_coupled.yaml"
HAND_URDF = ROOT / "urdf" / "hand.urdf"
EXCERPT = ROOT / "tests" / "data" / "qualisys_glove_excerpt.tsv"
FINGERS = ("index", "middle", "ring", "little")
GLOVE_MARKERS = {"hand_top", "hand_left", "hand_right"} | {f"{f}_{k}" for f in FINGERS + ("thumb",) for k in ("middle", "tip")}

FD_STEP = 1e-6
JACOBIAN_TOL = 1e-6
SETTLE_S = 0.5  # convergence time skipped before scoring
# Filter RMSE bounds after SETTLE_S on a 4 s, 240 Hz, 3 mm, 10 % occlusion recording with the true
# model [deg] (measured on seeds 0-5: at most 2.2, 3.3, 9.1, 18.8, 2.3, 7.4, 14.6; the DIP / IP are
# seen by one distal marker ~11 mm from the joint, so 3 mm of noise is ~15 deg in a single frame).
TRACKING_RMSE_DEG = {"mcp_abd": 4.0, "mcp_flex": 5.0, "_pip": 12.0, "_dip": 22.0, "thumb_cmc": 4.0, "thumb_mcp": 10.0, "thumb_ip": 18.0}
BASE_RMSE = (0.002, np.radians(2.0))  # [m], [rad] (measured at most 1.3 mm, 1.1 deg)


@pytest.fixture(scope="module")
def hand() -> MarkerModel:
    return MarkerModel.from_yaml(HAND)


def _random_state(model: MarkerModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random pose (joints inside the limits, the base anywhere) and perturbed parameters."""
    rng = np.random.default_rng(seed)
    q = model.integrate(model.random_configuration(rng), np.r_[rng.normal(0, 0.2, 3), rng.normal(0, 1.5, 3), np.zeros(model.nv - 6)])
    p = np.clip(model.p + rng.normal(0.0, 0.005, model.p.shape), model.params.lower, model.params.upper)
    return q, p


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


@pytest.mark.parametrize("path", [HAND, GLOVE], ids=["dense", "glove"])
@pytest.mark.parametrize("seed", [0, 1])
def test_dh_dq_matches_finite_differences_on_the_manifold(path, seed):
    model = MarkerModel.from_yaml(path)
    q, p = _random_state(model, seed)
    analytic = model.dh_dq(p, q)
    numeric = np.stack(
        [
            (model.h(p, model.integrate(q, FD_STEP * e)) - model.h(p, model.integrate(q, -FD_STEP * e))) / (2 * FD_STEP)
            for e in np.eye(model.nv)
        ],
        axis=-1,
    )
    assert analytic.shape == (model.n_markers, 3, 26)
    assert np.abs(analytic - numeric).max() < JACOBIAN_TOL


@pytest.mark.parametrize("path", [HAND, GLOVE], ids=["dense", "glove"])
@pytest.mark.parametrize("seed", [0, 1])
def test_dh_dp_matches_finite_differences(path, seed):
    model = MarkerModel.from_yaml(path)
    q, p = _random_state(model, seed)
    analytic = model.dh_dp(p, q)
    numeric = np.stack([(model.h(p + FD_STEP * e, q) - model.h(p - FD_STEP * e, q)) / (2 * FD_STEP) for e in np.eye(len(p))], axis=-1)
    assert analytic.shape == (model.n_markers, 3, len(p))
    assert np.abs(analytic - numeric).max() < JACOBIAN_TOL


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


def _rmse_by_class(model: MarkerModel, errors: np.ndarray) -> dict[str, float]:
    names = model.tangent_names
    rmse = np.sqrt(np.mean(errors**2, axis=0))
    def of_class(key: str, joint: str) -> bool:
        return key in joint and (key.startswith("thumb") or not joint.startswith("thumb"))

    return {
        key: float(np.degrees(max(rmse[names.index(j)] for j in model.joint_names if of_class(key, j))))
        for key in TRACKING_RMSE_DEG
    }


@pytest.fixture(scope="module")
def dense_track(hand):
    data, truth = simulate(hand, seconds=4.0, rate=240.0, noise=0.003, occlusion=0.1, seed=0)
    filtered, _ = track_recording(hand, data)
    errors = tracking_errors(hand, filtered, truth.time, truth.q)
    settled = filtered.time >= SETTLE_S
    return filtered, errors[settled], filtered.q_std[settled]


def test_whole_hand_tracking_within_bounds(hand, dense_track):
    _, errors, _ = dense_track
    rmse = _rmse_by_class(hand, errors)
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


def test_calibration_of_a_hand_25_percent_larger(hand):
    """Every segment 25 % longer than the model and markers ~2 mm off: calibration from 20 frames.

    Bounds (measured on seeds 0-2 in brackets): segment length RMS error <= 6 mm (2.9-3.7, from
    9.4 initially); marker RMS residual of the tracked calibrated model <= 6.5 mm, the noise's own
    3D RMS being 5.2 mm (5.1-5.2, from 9-10.4 uncalibrated); base <= 4 mm (1.6-2.4); MCP
    abduction / flexion <= 15 deg (4-10) and thumb CMC <= 8 deg (2-4). PIP, DIP and IP angles are
    not bounded here: with one marker per phalanx their absolute offsets follow the marker-offset
    priors (the directions `check` reports), 14-46 deg off after this calibration.
    """
    rng = np.random.default_rng(0)
    prm = hand.params
    true = hand.p.copy()
    true[prm.segments] *= 1.25
    true[prm.offsets] += rng.normal(0.0, 0.002, prm.offsets.stop - prm.offsets.start)
    data, _ = simulate(hand, seconds=3.0, rate=100.0, noise=0.003, seed=0, params=true)
    result = calibrate(hand, data.markers, frames=20)
    segment_error = (result.params - true)[prm.segments]
    assert np.sqrt(np.mean(segment_error**2)) <= 0.006

    test, truth = simulate(hand, seconds=3.0, rate=240.0, noise=0.003, occlusion=0.1, seed=100, params=true)
    calibrated = result.model
    track, _ = track_recording(calibrated, test)
    predicted = np.array([calibrated.positions(q) for q in track.q])
    assert np.sqrt(np.nanmean(np.sum((predicted - test.markers) ** 2, axis=2))) <= 0.0065
    errors = tracking_errors(calibrated, track, truth.time, truth.q)[track.time >= SETTLE_S]
    rmse = _rmse_by_class(calibrated, errors)
    assert rmse["mcp_abd"] <= 15.0 and rmse["mcp_flex"] <= 15.0 and rmse["thumb_cmc"] <= 8.0
    assert np.sqrt(np.mean(errors[:, :3] ** 2, axis=0)).max() <= 0.004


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


# the real glove recording (an excerpt: 200 frames at 100 Hz, mm) --------------------------------


@pytest.fixture(scope="module")
def glove_calibrated():
    glove = MarkerModel.from_yaml(GLOVE)
    data = read_markers(EXCERPT, names=glove.marker_names)
    return glove, data, calibrate(glove, data.markers, frames=15)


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


def _coupling_gap(model: MarkerModel, qs: np.ndarray) -> float:
    """Mean |DIP - 0.667 PIP| [rad] over the four fingers and poses qs (N, nq)."""
    angles = np.array([model.joint_values(q) for q in qs])
    pip = angles[:, [model.joint_names.index(f"{f}_pip") for f in FINGERS]]
    dip = angles[:, [model.joint_names.index(f"{f}_dip") for f in FINGERS]]
    return float(np.mean(np.abs(dip - 0.667 * pip)))


def test_glove_calibration_with_couplings_keeps_them(glove_calibrated):
    """glove_coupled.yaml on the same 15 frames: the calibrated poses keep DIP ≈ 2/3 PIP (measured gap 0.06 deg
    against 23 deg uncoupled, where the markers leave the PIP/DIP split to chance), the fit stays as good,
    and the estimates change (the couplings decide the split the markers do not)."""
    glove, data, plain = glove_calibrated
    coupled = MarkerModel.from_yaml(GLOVE_COUPLED)
    result = calibrate(coupled, data.markers, frames=plain.frames)
    assert _coupling_gap(coupled, result.q) < 0.1 * _coupling_gap(glove, plain.q)
    assert result.rms_m.max() <= 0.002
    assert np.max(np.abs(result.params - plain.params)) > 1e-4  # [m]
    assert not {f"{f}_dip" for f in FINGERS} & set(result.undetermined)


def test_glove_coupling_pulls_dip_towards_two_thirds_of_pip(glove_calibrated):
    _, data, result = glove_calibrated
    coupled = MarkerModel.from_yaml(GLOVE_COUPLED).with_params(result.params)
    gaps = []
    for model in (result.model, coupled):
        track, _ = track_recording(model, data)
        assert _marker_rms(model, track, data.markers).max() <= 0.008
        gaps.append(_coupling_gap(model, track.q))
    assert gaps[1] < gaps[0]
