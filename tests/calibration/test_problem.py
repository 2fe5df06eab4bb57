"""The MAP problem (problem.py): its sparse Jacobian and per-frame blocks against finite differences, its size linear in
the frames, the couplings' term deciding what the markers leave open (the index finger, the real glove).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.poses import seed_poses
from artic_est.calibration.problem import _Preconditioned, _Problem
from artic_est.calibration.subjects import perturbed_subject
from artic_est.config import CouplingConfig

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER
from hands import FINGERS, GLOVE_COUPLED, dip_pip_gap, glove_calibrated
from subjects import NOISE_M, recording

JACOBIAN_STEP = 1e-6
JACOBIAN_TOLERANCE = 1e-5  # inf-norm, residuals in noise units
DIP_FOLLOWS_PIP = CouplingConfig("dip_flex", "pip_flex", 2.0 / 3.0, 0.05)  # [rad]


def coupled_finger() -> MarkerModel:
    """The index finger with a soft DIP ≈ 2/3 PIP coupling (std 0.05 rad)."""
    config = MarkerModel.from_yaml(INDEX_FINGER).config
    return MarkerModel(dataclasses.replace(config, couplings=(DIP_FOLLOWS_PIP,)))


def coupling_gap(model: MarkerModel, qs: np.ndarray) -> np.ndarray:
    """|q[dip] - 2/3 q[pip]| (N,) [rad] of poses qs."""
    values = np.array([model.joint_values(q) for q in qs])
    return np.abs(values[:, model.joint_names.index("dip_flex")] - DIP_FOLLOWS_PIP.ratio * values[:, model.joint_names.index("pip_flex")])


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.mark.parametrize(
    "path", [INDEX_FINGER, CHAIN, CHAIN_FLOATING, "coupled"], ids=["index_finger", "chain", "chain_floating", "coupled"]
)
def test_sparse_jacobian_matches_finite_differences(path):
    """The analytic sparse Jacobian of the whitened variables (z), coupling rows included, against central differences."""
    model = coupled_finger() if path == "coupled" else MarkerModel.from_yaml(path)
    rng = np.random.default_rng(8)
    truth = perturbed_subject(model, rng)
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
    qs, clean = recording(model, perturbed_subject(model, rng), 5, rng, margin=0.2)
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


def test_couplings_decide_what_the_markers_leave_open(finger):
    """Half the frames miss the distal marker (m7), the only one past the DIP: there the coupling alone decides the DIP.

    With it those poses keep DIP = 2/3 PIP, and the seeds (per-frame IK) already do; without it those
    DIPs stay wherever the seed left them.
    """
    coupled = coupled_finger()
    rng = np.random.default_rng(13)
    truth = perturbed_subject(finger, rng)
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


@pytest.fixture(scope="module", name="glove_calibrated")
def glove_calibrated_fixture():
    return glove_calibrated()


def test_glove_calibration_with_couplings_keeps_them(glove_calibrated):
    """glove_coupled.yaml on the same 15 frames: the calibrated poses keep DIP ≈ 2/3 PIP (measured gap 0.06 deg
    against 23 deg uncoupled, where the markers leave the PIP/DIP split to chance), the fit stays as good,
    and the estimates change (the couplings decide the split the markers do not)."""
    glove, data, plain = glove_calibrated
    coupled = MarkerModel.from_yaml(GLOVE_COUPLED)
    result = calibrate(coupled, data.markers, frames=plain.frames)
    assert dip_pip_gap(coupled, result.q) < 0.1 * dip_pip_gap(glove, plain.q)
    assert result.rms_m.max() <= 0.002
    assert np.max(np.abs(result.params - plain.params)) > 1e-4  # [m]
    assert not {f"{f}_dip" for f in FINGERS} & set(result.undetermined)
