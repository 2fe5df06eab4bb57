"""Per-frame IK (ik.py): known poses from noise-free markers, a minimum on noisy ones, limits, missing markers, Kabsch."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from artic_est.body.ik import align_base, rigid_alignment, solve_ik
from artic_est.body.model import MarkerModel

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, assert_close

POSE_TOL = 1e-7  # inf-norm of q ⊖ q_true [rad] or [m] from noise-free markers
FD_STEP = 1e-6
GRADIENT_RATIO = 1e-6  # inf-norm of the cost's gradient at the fitted minimum over that at the true pose


def random_pose(model: MarkerModel, rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    """A q inside the limits (shrunk by margin); a floating base moved ~5 cm and turned ~0.5 rad off its prior."""
    q = model.random_configuration(rng, margin)
    if model.floating:
        q = model.integrate(q, np.r_[rng.normal(0.0, 0.05, 3), rng.normal(0.0, 0.5, 3), np.zeros(model.nv - 6)])
    return q


def half_chi_square(model: MarkerModel, q: np.ndarray, frame: np.ndarray) -> float:
    """1/2 Σ over the seen markers of |model marker - measured|² / σ²: what solve_ik minimises."""
    r = (model.positions(q) - frame) / model.marker_std[:, None]
    return 0.5 * float(np.nansum(r**2))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_a_known_pose_from_its_noise_free_markers(model_path, seed):
    """From the default start (the zero pose, a floating base aligned by Kabsch first)."""
    model = MarkerModel.from_yaml(model_path)
    q_true = random_pose(model, np.random.default_rng(seed))
    result = solve_ik(model, model.positions(q_true))
    assert np.abs(model.difference(q_true, result.q)).max() < POSE_TOL
    assert result.rms_m < 1e-9 and result.n_visible == model.n_markers and 0 < result.iterations <= 30


@pytest.mark.parametrize("path", [CHAIN, CHAIN_FLOATING], ids=["chain", "chain_floating"])
def test_noisy_markers_give_a_minimum_of_the_weighted_cost(path):
    """The cost's gradient by central differences on the manifold (pin.integrate) vanishes at the result."""
    model = MarkerModel.from_yaml(path)
    rng = np.random.default_rng(3)
    q_true = random_pose(model, rng, margin=0.2)  # a minimum off the limits
    frame = model.positions(q_true) + rng.normal(0.0, 0.002, (model.n_markers, 3))
    result = solve_ik(model, frame)

    def gradient(q: np.ndarray) -> np.ndarray:
        return np.array(
            [
                (half_chi_square(model, model.integrate(q, FD_STEP * e), frame)
                 - half_chi_square(model, model.integrate(q, -FD_STEP * e), frame)) / (2 * FD_STEP)
                for e in np.eye(model.nv)
            ]
        )  # fmt: skip

    assert np.abs(gradient(result.q)).max() < GRADIENT_RATIO * np.abs(gradient(q_true)).max()
    assert half_chi_square(model, result.q, frame) < half_chi_square(model, q_true, frame)  # it fits the noise, too
    residual = model.positions(result.q) - frame
    assert_close(result.rms_m, np.sqrt(np.mean(np.sum(residual**2, axis=1))), atol=1e-15)


def test_missing_markers_are_left_out():
    model = MarkerModel.from_plugin("index_finger")
    q_true = random_pose(model, np.random.default_rng(4))
    frame = model.positions(q_true)
    frame[[0, 4]] = np.nan  # m1 on the (fixed) metacarpal, m5 on the intermediate phalanx: the rest still tell the pose
    result = solve_ik(model, frame)
    assert result.n_visible == 5
    assert np.abs(model.difference(q_true, result.q)).max() < POSE_TOL and result.rms_m < 1e-9


def test_a_marker_missing_one_coordinate_is_left_out():
    model = MarkerModel.from_plugin("index_finger")
    q_true = random_pose(model, np.random.default_rng(4))
    frame = model.positions(q_true)
    frame[0, 1] = np.nan
    result = solve_ik(model, frame)
    assert result.n_visible == 6 and np.abs(model.difference(q_true, result.q)).max() < POSE_TOL


def test_a_frame_with_no_marker_returns_the_start_inside_the_limits_and_leaves_q0_alone():
    model = MarkerModel.from_plugin("index_finger")
    q0 = model.neutral()
    k = model.joint_tangent_index("pip_flex")
    q0[k] = model.upper[k] + 0.5
    before = q0.copy()
    result = solve_ik(model, np.full((model.n_markers, 3), np.nan), q0=q0)
    assert result.n_visible == 0 and result.iterations == 0 and np.isnan(result.rms_m)
    assert result.q[k] == model.upper[k]
    assert_close(q0, before, atol=0.0)  # the caller's start is not clipped in place


def test_a_pose_beyond_a_limit_is_fitted_on_that_limit():
    model = MarkerModel.from_plugin("index_finger")
    q_true = model.neutral()
    k = model.joint_tangent_index("pip_flex")
    q_true[k] = model.upper[k] + 0.3  # markers of a PIP flexed past its range
    result = solve_ik(model, model.positions(q_true))
    assert result.q[k] == model.upper[k]
    assert np.all(result.q >= model.lower) and np.all(result.q <= model.upper)
    assert result.rms_m > 1e-3  # the markers cannot be reached inside the limits


def test_rigid_alignment_recovers_a_known_motion_and_never_a_reflection():
    rng = np.random.default_rng(5)
    points = rng.normal(0.0, 0.05, (6, 3))
    motion = pin.SE3(pin.exp3(rng.normal(0.0, 1.0, 3)), rng.normal(0.0, 0.3, 3))
    found = rigid_alignment(points, points @ motion.rotation.T + motion.translation)
    assert_close(found.homogeneous, motion.homogeneous, atol=1e-12)
    mirrored = points * np.array([1.0, 1.0, -1.0])  # no rotation maps points onto their mirror image
    assert_close(np.linalg.det(rigid_alignment(points, mirrored).rotation), 1.0, atol=1e-12)


def test_align_base_moves_only_a_floating_base_onto_the_markers():
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    q_true = random_pose(model, np.random.default_rng(6))
    frame = model.positions(q_true)
    q = q_true.copy()
    q[:7] = model.neutral()[:7]  # the right joints, the base at its prior
    before = q.copy()
    aligned = align_base(model, frame, q)
    assert_close(model.difference(q_true, aligned), np.zeros(model.nv), atol=1e-9)
    assert_close(q, before, atol=0.0)
    few = frame.copy()
    few[2:] = np.nan  # two markers cannot fix a rigid motion
    assert align_base(model, few, q) is q
    fixed = MarkerModel.from_yaml(INDEX_FINGER)
    q_fixed = fixed.neutral()
    assert align_base(fixed, fixed.positions(random_pose(fixed, np.random.default_rng(7))), q_fixed) is q_fixed
