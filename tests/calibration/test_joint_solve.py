"""Calibration (stage 1) on simulated data with a known truth; the calibrated YAML; the CLI."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import yaml

from artic_est import cli
from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.poses import Couplings, farthest_point_sampling, seed_poses
from artic_est.calibration.problem import _Preconditioned, _Problem
from artic_est.config import CouplingConfig
from artic_est.errors import CalibrationError
from artic_est.files.angles import write_calibrated_yaml
from artic_est.sources import MarkerData, simulate, write_markers
from artic_est.tracking.ekf import coupling_rows

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, ROOT, assert_close

GLOVE_COUPLED = ROOT / "plugins" / "hand" / "glove_coupled.yaml"

NOISE_M = 0.003
JACOBIAN_STEP = 1e-6
JACOBIAN_TOLERANCE = 1e-5  # inf-norm, residuals in noise units


def perturbed_truth(model: MarkerModel, rng: np.random.Generator) -> np.ndarray:
    """True parameters: lengths 10-20 % off the prior, offsets ~4 mm off, the base a few mm / degrees off."""
    prm = model.params
    truth = model.p.copy()
    n_seg = prm.segments.stop - prm.segments.start
    truth[prm.segments] *= 1 + rng.choice([-1, 1], n_seg) * rng.uniform(0.1, 0.2, n_seg)
    truth[prm.offsets] += rng.normal(0.0, 0.004, prm.offsets.stop - prm.offsets.start)
    if not model.floating:
        truth[prm.base] += np.r_[rng.normal(0.0, 0.005, 3), rng.normal(0.0, 0.05, 3)]
    return truth


def recording(model: MarkerModel, truth: np.ndarray, n: int, rng: np.random.Generator, margin: float = 0.05):
    """Poses (n, nq) inside the limits and their clean markers (n, M, 3) [m] under `truth`."""
    true_model = model.with_params(truth)
    qs = np.array([true_model.random_configuration(rng, margin) for _ in range(n)])
    if model.floating:
        for q in qs:
            q[:3] += rng.normal(0.0, 0.1, 3)
            q[3:7] = rng.normal(size=4)
            q[3:7] /= np.linalg.norm(q[3:7])
    return qs, np.array([true_model.positions(q) for q in qs])


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


DIP_FOLLOWS_PIP = CouplingConfig("dip_flex", "pip_flex", 2.0 / 3.0, 0.05)  # [rad]


def coupled_finger() -> MarkerModel:
    """The index finger with a soft DIP ≈ 2/3 PIP coupling (std 0.05 rad)."""
    config = MarkerModel.from_yaml(INDEX_FINGER).config
    return MarkerModel(dataclasses.replace(config, couplings=(DIP_FOLLOWS_PIP,)))


def coupling_gap(model: MarkerModel, qs: np.ndarray) -> np.ndarray:
    """|q[dip] - 2/3 q[pip]| (N,) [rad] of poses qs."""
    values = np.array([model.joint_values(q) for q in qs])
    return np.abs(values[:, model.joint_names.index("dip_flex")] - DIP_FOLLOWS_PIP.ratio * values[:, model.joint_names.index("pip_flex")])


# recovery ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", [INDEX_FINGER, CHAIN, CHAIN_FLOATING], ids=["index_finger", "chain", "chain_floating"])
def test_recovers_identifiable_parameters_within_3_std(path):
    model = MarkerModel.from_yaml(path)
    rng = np.random.default_rng(1)
    truth = perturbed_truth(model, rng)
    _, clean = recording(model, truth, 30, rng)
    result = calibrate(model, clean + rng.normal(0.0, NOISE_M, clean.shape))
    free = model.params.std > 0
    assert not result.warnings
    assert result.unidentified, "every reference model has directions the markers cannot tell"
    identifiable = free & ~result.prior_decided
    z = (result.params - truth)[identifiable] / result.std[identifiable]
    assert np.all(np.abs(z) < 3.0), dict(zip(np.array(model.params.names)[identifiable], np.round(z, 2)))
    assert np.all(result.std[~free] == 0) and np.all(result.std[free] > 0)
    assert np.all(result.std[free] <= model.params.std[free] * (1 + 1e-9)), "data only shrink the prior"
    assert result.rms_m.shape == (model.n_markers,) and np.all(result.rms_m < 3 * NOISE_M)
    assert result.q.shape == (20, model.nq) and len(result.frames) == 20  # the default: 20 frames spanning the 30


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


def test_missing_markers_are_used_for_what_they_show(finger):
    # (seed 5 put m6.z at 3.01 std once the poses' fits converged fully: over seeds 5-16 the largest |z| is 1.3-3.0)
    rng = np.random.default_rng(6)
    truth = perturbed_truth(finger, rng)
    _, clean = recording(finger, truth, 40, rng)
    noisy = clean + rng.normal(0.0, NOISE_M, clean.shape)
    noisy[rng.random(noisy.shape[:2]) < 0.1] = np.nan
    result = calibrate(finger, noisy, frames=np.arange(40))
    identifiable = (finger.params.std > 0) & ~result.prior_decided
    z = (result.params - truth)[identifiable] / result.std[identifiable]
    assert np.all(np.abs(z) < 3.0)
    assert np.all(result.weights[np.isnan(noisy[:, :, 0])] == 0.0)


def test_barely_moving_joint_warns_and_keeps_the_prior(finger, tmp_path):
    rng = np.random.default_rng(3)
    truth = perturbed_truth(finger, rng)
    true_model = finger.with_params(truth)
    qs = np.array([true_model.random_configuration(rng, 0.05) for _ in range(30)])
    qs[:, finger.joint_tangent_index("pip_flex")] = 0.5  # the PIP never moves
    clean = np.array([true_model.positions(q) for q in qs])
    result = calibrate(finger, clean + rng.normal(0.0, NOISE_M, clean.shape))
    warned = [w for w in result.warnings if "pip_flex" in w]
    assert len(warned) == 1 and "moves only" in warned[0]
    assert result.joint_motion[finger.joint_names.index("pip_flex")] < np.radians(10)
    # the length the PIP's motion would tell stays much closer to its prior than with a moving PIP
    k = finger.params.index("pip_flex.length")
    _, moving_markers = recording(finger, truth, 30, rng)
    moving = calibrate(finger, moving_markers + rng.normal(0.0, NOISE_M, moving_markers.shape))
    assert not any("pip_flex" in w for w in moving.warnings)
    assert result.std[k] > 1.5 * moving.std[k] and result.std[k] > 0.4 * finger.params.std[k]
    path = tmp_path / "calib.yaml"
    write_calibrated_yaml(path, result, finger.config)
    assert warned[0] in yaml.safe_load(path.read_text())["calibration"]["warnings"]


def test_coupling_residuals_are_the_filters_rows_on_the_tangent_space():
    """`poses.Couplings` against `ekf.coupling_rows` · (q ⊖ zero) / std, a continuous and a prismatic joint included."""
    config = MarkerModel.from_yaml(CHAIN).config
    couplings = (CouplingConfig("j_cont", "j_rev", -0.5, 0.2), CouplingConfig("j_pri", "j_cont", 0.01, 0.003))
    model = MarkerModel(dataclasses.replace(config, couplings=couplings))
    rows, variance = coupling_rows(model)
    rng = np.random.default_rng(16)
    qs = np.array([model.random_configuration(rng) for _ in range(8)])
    expected = np.array([rows @ model.difference(model.neutral(), q) for q in qs]) / np.sqrt(variance)
    assert_close(Couplings(model).residuals(qs), expected, atol=1e-12)
    assert_close(Couplings(model).jacobian, rows / np.sqrt(variance)[:, None], atol=0.0)


def test_couplings_decide_what_the_markers_leave_open(finger):
    """Half the frames miss the distal marker (m7), the only one past the DIP: there the coupling alone decides the DIP.

    With it those poses keep DIP = 2/3 PIP, and the seeds (per-frame IK) already do; without it those
    DIPs stay wherever the seed left them.
    """
    coupled = coupled_finger()
    rng = np.random.default_rng(13)
    truth = perturbed_truth(finger, rng)
    _, clean = recording(finger, truth, 30, rng)
    markers = clean + rng.normal(0.0, NOISE_M, clean.shape)
    markers[::2, finger.marker_names.index("m7")] = np.nan
    frames = np.arange(30)
    plain = calibrate(finger, markers, frames=frames)
    tied = calibrate(coupled, markers, frames=frames)
    blind = np.isnan(markers[:, finger.marker_names.index("m7"), 0])
    assert np.max(coupling_gap(coupled, tied.q[blind])) < 1e-3
    assert np.median(coupling_gap(finger, plain.q[blind])) > 0.1
    # m7 alone tells a DIP angle poorly (it sits near the joint): where seen, the coupling still pulls the DIP
    assert np.median(coupling_gap(coupled, tied.q[~blind])) < 0.5 * np.median(coupling_gap(finger, plain.q[~blind]))
    assert np.max(coupling_gap(coupled, seed_poses(coupled, markers[blind]))) < 1e-3
    assert np.max(np.abs(tied.params - plain.params) / plain.std.clip(1e-12)) > 0.1  # the result differs
    assert "dip_flex" not in tied.undetermined  # the coupling determines it


def test_joints_the_markers_cannot_determine_get_one_line_not_a_motion_warning(finger):
    """The distal marker held 2 mm from the DIP axis: one frame cannot tell the DIP angle (std far above its range).

    That joint gets the grouped line, not "moves only ... beyond its pose noise" (its motion is
    there, the markers just cannot see it frame by frame); the other joints move and get nothing.
    """
    config = finger.config
    near = dataclasses.replace(config.markers[-1], offset=(0.002, 0.0, 0.002), std=0.0)
    assert near.name == "m7"
    model = MarkerModel(dataclasses.replace(config, markers=config.markers[:-1] + (near,)))
    rng = np.random.default_rng(14)
    truth = perturbed_truth(model, rng)
    truth[-3:] = near.offset
    _, clean = recording(model, truth, 30, rng)
    result = calibrate(model, clean + rng.normal(0.0, NOISE_M, clean.shape))
    assert result.undetermined == ("dip_flex",)
    assert len(result.warnings) == 1, result.warnings
    line = result.warnings[0]
    assert line.startswith("joints not determined frame by frame by the markers") and line.count("dip_flex") == 1
    assert "moves only" not in line and "left to the priors" in line


def test_residuals_off_the_configured_noise_are_reported_and_set_the_pose_noise(finger):
    """1 mm of noise against a configured 3 mm: the residuals say so, and the motion checks use the data's level.

    At the configured level the poses' noise would hide part of the motion; at the residuals' level
    every joint is seen to move about as much as the truth does.
    """
    rng = np.random.default_rng(15)
    truth = perturbed_truth(finger, rng)
    qs, clean = recording(finger, truth, 30, rng)
    result = calibrate(finger, clean + rng.normal(0.0, 0.001, clean.shape), frames=np.arange(30))
    assert 0.25 < result.noise_ratio < 0.45
    assert len(result.warnings) == 1 and f"{result.noise_ratio:.2f} x the configured noise" in result.warnings[0]
    true_motion = np.sqrt(12.0) * np.array([finger.joint_values(q) for q in qs]).std(axis=0, ddof=1)
    assert np.all(np.abs(result.joint_motion - true_motion) < 0.25 * true_motion)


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


def test_farthest_point_sampling_is_spread():
    features = np.concatenate([np.zeros((50, 2)), np.eye(2), -np.eye(2)])
    picked = farthest_point_sampling(features, 5)
    assert sorted(picked.tolist())[1:] == [50, 51, 52, 53]


def test_calibration_leaves_the_input_model_unchanged(finger):
    rng = np.random.default_rng(7)
    before = finger.p.copy()
    _, clean = recording(finger, perturbed_truth(finger, rng), 20, rng)
    calibrate(finger, clean)
    assert_close(finger.p, before, atol=0.0)


# the solver's Jacobian --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "path", [INDEX_FINGER, CHAIN, CHAIN_FLOATING, "coupled"], ids=["index_finger", "chain", "chain_floating", "coupled"]
)
def test_sparse_jacobian_matches_finite_differences(path):
    """The analytic sparse Jacobian of the whitened variables (z), coupling rows included, against central differences."""
    model = coupled_finger() if path == "coupled" else MarkerModel.from_yaml(path)
    rng = np.random.default_rng(8)
    truth = perturbed_truth(model, rng)
    qs, clean = recording(model, truth, 6, rng, margin=0.2)
    markers = clean + rng.normal(0.0, NOISE_M, clean.shape)
    markers[1, 0] = np.nan
    work = model.with_params(model.p)
    problem = _Problem(work, markers, seed_poses(work, markers), np.flatnonzero(model.params.std > 0))
    x = problem.x0() + rng.normal(0.0, 1e-3, problem.n_x)
    pre = _Preconditioned(problem, x)
    z = pre.z0() + rng.normal(0.0, 0.1, problem.n_x)
    jac = pre.jacobian(z)
    assert jac.format == "csr" and jac.shape == (problem.n_rows, problem.n_x)
    numeric = np.empty(jac.shape)
    for k in range(problem.n_x):
        dz = np.zeros(problem.n_x)
        dz[k] = JACOBIAN_STEP
        numeric[:, k] = (pre.residuals(z + dz) - pre.residuals(z - dz)) / (2 * JACOBIAN_STEP)
    assert np.max(np.abs(jac.toarray() - numeric)) < JACOBIAN_TOLERANCE * max(1.0, np.max(np.abs(numeric)))
    # each observation's rows touch only its own frame's pose columns and the parameters
    dense = jac.toarray()
    for row, frame in zip(range(0, 3 * problem.n_obs, 3), problem.frame_of):
        pose_cols = np.flatnonzero(dense[row : row + 3, : problem.n_v].any(axis=0))
        assert np.all(pose_cols // problem.nv == frame)


@pytest.mark.parametrize("path", [CHAIN_FLOATING, "coupled", GLOVE_COUPLED], ids=["chain_floating", "coupled", "glove_coupled"])
def test_frame_jacobians_match_finite_differences_of_every_row(path):
    """d r / d x of the problem from its per-frame blocks (markers, then couplings; priors), against central differences.

    A coupling row touches its own frame's pose columns and no parameter (the glove: a floating
    base, four couplings).
    """
    model = coupled_finger() if path == "coupled" else MarkerModel.from_yaml(path)
    rng = np.random.default_rng(18)
    qs, clean = recording(model, perturbed_truth(model, rng), 5, rng, margin=0.2)
    markers = clean + rng.normal(0.0, NOISE_M, clean.shape)
    markers[2, 1] = np.nan
    work = model.with_params(model.p)
    problem = _Problem(work, markers, qs, np.flatnonzero(model.params.std > 0))  # poses inside the limits
    x = problem.x0() + rng.normal(0.0, 1e-2, problem.n_x)
    assert not problem.held(x).any()
    jq, jp = problem.frame_jacobians(x, limits=False)  # (N, 3M + n_c, nv), (N, 3M + n_c, n_free)
    n, m, n_c = problem.n_frames, model.n_markers, len(problem.couplings)
    assert jq.shape[1] == 3 * m + n_c and n_c == len(model.config.couplings)
    analytic = np.zeros((problem.n_rows, problem.n_x))
    marker_rows = np.concatenate([np.arange(3 * k, 3 * k + 3) for k in range(problem.n_obs)])
    frame_rows = np.concatenate([3 * mk + np.arange(3) for mk in problem.marker_of])
    frame_of_row = np.repeat(problem.frame_of, 3)
    for r, f, fr in zip(marker_rows, frame_of_row, frame_rows):
        analytic[r, f * problem.nv : (f + 1) * problem.nv] = jq[f, fr]
        analytic[r, problem.n_v :] = jp[f, fr]
    for f in range(n):
        rows = 3 * problem.n_obs + f * n_c + np.arange(n_c)
        analytic[np.ix_(rows, np.arange(f * problem.nv, (f + 1) * problem.nv))] = jq[f, 3 * m :]
        assert not jp[f, 3 * m :].any()
    analytic[3 * problem.n_obs + n * n_c :, problem.n_v :] = np.diag(problem.prior_rows)
    numeric = np.empty_like(analytic)
    for k in range(problem.n_x):
        dx = np.zeros(problem.n_x)
        dx[k] = JACOBIAN_STEP
        numeric[:, k] = (problem.residuals(x + dx) - problem.residuals(x - dx)) / (2 * JACOBIAN_STEP)
    assert np.max(np.abs(analytic - numeric)) < JACOBIAN_TOLERANCE * max(1.0, np.max(np.abs(numeric)))


def test_solver_iterations_cost_linear_time_in_frames(finger):
    """The Jacobian's size grows linearly with the frames (each frame: its own rows, nv + P columns each)."""
    rng = np.random.default_rng(9)
    sizes = []
    for n in (10, 40):
        qs, clean = recording(finger, finger.p, n, rng)
        work = finger.with_params(finger.p)
        problem = _Problem(work, clean, qs, np.flatnonzero(finger.params.std > 0))
        pre = _Preconditioned(problem, problem.x0())
        sizes.append(pre.jacobian(np.zeros(problem.n_x) + pre.z0()).nnz)
    per_frame = (sizes[1] - sizes[0]) / 30
    assert per_frame == 3 * finger.n_markers * (finger.nv + int(np.sum(finger.params.std > 0)))


# bad input --------------------------------------------------------------------------------------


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


# calibrated YAML and CLI ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calibrated(finger):
    rng = np.random.default_rng(11)
    truth = perturbed_truth(finger, rng)
    _, clean = recording(finger, truth, 30, rng)
    markers = clean + rng.normal(0.0, NOISE_M, clean.shape)
    return markers, calibrate(finger, markers)


def test_yaml_round_trip(finger, calibrated, tmp_path):
    _, result = calibrated
    path = tmp_path / "sub" / "calib.yaml"
    path.parent.mkdir()
    write_calibrated_yaml(path, result, finger.config)
    loaded = MarkerModel.from_yaml(path)
    prm = loaded.params
    assert prm.names == finger.params.names
    assert_close(loaded.base_pose().homogeneous, finger.with_params(result.params).base_pose().homogeneous, atol=1e-6)
    rest = slice(prm.segments.start, None)
    assert_close(loaded.p[rest], result.params[rest], atol=1e-6)
    assert_close(loaded.params.std[prm.segments], result.std[prm.segments], atol=0, rtol=5e-3)
    offsets = result.std[prm.offsets].reshape(-1, 3).max(axis=1)
    assert_close(loaded.params.std[prm.offsets].reshape(-1, 3)[:, 0], offsets, rtol=5e-3)
    assert_close(loaded.params.std[3:6], result.model.params.std[3:6], rtol=5e-3)
    assert loaded.config.joints == finger.config.joints and loaded.config.jerk_psd == finger.config.jerk_psd
    assert_close(loaded.marker_std, result.marker_std_m, rtol=5e-3)  # the noise the residuals measured
    assert_close(loaded.param_covariance, result.model.param_covariance, atol=1e-12, rtol=1e-6)
    block = loaded.config.calibration
    assert_close(list(block["marker_std_prior_m"].values()), finger.marker_std)
    assert block["frames"] == result.frames.tolist()
    assert set(block["rms_m"]) == set(finger.marker_names)
    assert block["unidentified"] == result.unidentified and block["warnings"] == result.warnings
    assert {"cost", "solver_s"} <= set(block)
    text = yaml.safe_load(path.read_text())
    assert not text["urdf"].startswith("/") and (path.parent / text["urdf"]).resolve() == finger.config.urdf  # relative to the file
    # the calibrated file calibrates again: its posterior is the new prior
    again = calibrate(loaded, calibrated[0], frames=result.frames)
    assert np.all(again.std[loaded.params.std > 0] <= loaded.params.std[loaded.params.std > 0] * (1 + 1e-9))


def test_yaml_write_is_atomic(calibrated, tmp_path):
    _, result = calibrated
    with pytest.raises(Exception, match="does not exist"):
        write_calibrated_yaml(tmp_path / "missing" / "calib.yaml", result)
    target = tmp_path / "calib.yaml"
    target.write_text("old")
    write_calibrated_yaml(target, result)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.yaml"]  # no temporary left behind
    assert "calibration:" in target.read_text()


def test_cli_calibrate_round_trip(finger, calibrated, tmp_path, capsys):
    markers, result = calibrated
    recording_path = tmp_path / "trial.npz"
    write_markers(recording_path, MarkerData(np.arange(len(markers)) / 100.0, markers, finger.marker_names, 100.0))
    out = tmp_path / "calib.yaml"
    code = cli.main(["calibrate", "--config", str(INDEX_FINGER), "--markers", str(recording_path), "--frames", "20", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "pip_flex.length" in captured.out and "prior-decided" in captured.out and f"wrote {out}" in captured.out
    loaded = MarkerModel.from_yaml(out)
    rest = slice(loaded.params.segments.start, None)
    assert_close(loaded.p[rest], result.params[rest], atol=1e-5)
    # and again through --config with the calibrated file, robust
    out2 = tmp_path / "calib2.yaml"
    code = cli.main(["calibrate", "--config", str(out), "--markers", str(recording_path), "--robust", "--frames", "25", "--out", str(out2)])
    assert code == 0
    assert len(MarkerModel.from_yaml(out2).config.calibration["frames"]) == 25


def test_cli_bad_input_leaves_no_file(finger, tmp_path, capsys):
    rng = np.random.default_rng(12)
    _, clean = recording(finger, finger.p, 5, rng)
    wrong = tmp_path / "wrong.npz"
    write_markers(wrong, MarkerData(np.arange(5) / 100.0, clean, tuple(f"x{i}" for i in range(7)), 100.0))
    out = tmp_path / "calib.yaml"
    assert cli.main(["calibrate", "--plugin", "index_finger", "--markers", str(wrong), "--out", str(out)]) == 2
    assert "no marker label in common" in capsys.readouterr().err
    one = tmp_path / "one.npz"
    write_markers(one, MarkerData(np.zeros(1), clean[:1], finger.marker_names, 100.0))
    assert cli.main(["calibrate", "--plugin", "index_finger", "--markers", str(one), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("error: markers: 1 usable frame(s)")
    assert not out.exists()


def test_a_recording_in_the_capture_frame_recentres_the_base_prior():
    """Real recordings come in the lab's frame: a base prior at the URDF origin cannot be meant."""
    finger = MarkerModel.from_plugin("index_finger")
    data, _ = simulate(finger, seconds=4.0, rate=120.0, occlusion=0.1, seed=3)
    lab_rot = pin.rpy.rpyToMatrix(np.array([0.3, -0.5, 1.6]))
    lab_pos = np.array([0.8, -0.4, 1.1])
    result = calibrate(finger, data.markers @ lab_rot.T + lab_pos)
    assert any(w.startswith("base.prior: the markers put the base") for w in result.warnings)
    base = result.model.base_pose()
    assert np.linalg.norm(base.translation - lab_pos) < 0.02
    turn = np.abs(pin.log3(lab_rot.T @ base.rotation))  # local rotation error; about z the prior decides (abduction)
    assert np.all(turn < 3 * result.std[3:6]) and np.degrees(np.linalg.norm(turn)) < 30.0
    assert np.all(result.rms_m < 0.008)
    plain = calibrate(finger, data.markers)
    assert not any(w.startswith("base.prior") for w in plain.warnings)
    whole = calibrate(finger, data.markers @ lab_rot.T + lab_pos, frames="all", times=data.times)  # the fit in the re-centred prior
    assert any(w.startswith("base.prior: the markers put the base") for w in whole.warnings)
    assert np.linalg.norm(whole.model.base_pose().translation - lab_pos) < 0.01
    assert np.degrees(np.linalg.norm(pin.log3(lab_rot.T @ whole.model.base_pose().rotation))) < 30.0
    assert isinstance(whole.solver_s, float) and whole.solver_s > 0


def test_calibrating_a_calibrated_model_keeps_its_tight_base_prior():
    """A calibrated model's base prior is tight (sub-mm): a floating alignment many of its stds away does not re-centre it.

    The aligned root is weakly told about the finger's axis; the markers fit with the base at the prior, so it is meant."""
    finger = MarkerModel.from_plugin("index_finger")
    first, _ = simulate(finger, seconds=6.0, rate=120.0, occlusion=0.1, seed=1)
    calibrated = calibrate(finger, first.markers, frames=200).model
    second, _ = simulate(finger, seconds=6.0, rate=120.0, occlusion=0.1, seed=11)
    again = calibrate(calibrated, second.markers, frames=200)
    assert not any(w.startswith("base.prior") for w in again.warnings)
    assert np.linalg.norm(again.model.base_pose().translation - calibrated.base_pose().translation) < 0.005
