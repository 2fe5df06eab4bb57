"""MarkerModel: Jacobians against finite differences on the manifold (finger, chains, the hand and glove), markers, parameters."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.body.plugins import plugin_names

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, INDEX_FINGER_URDF, MODELS, assert_close
from hands import GLOVE, HAND

FD_STEP = 1e-6
JACOBIAN_TOL = 1e-6
JACOBIAN_MODELS = pytest.mark.parametrize(
    "model_path", [INDEX_FINGER, CHAIN, CHAIN_FLOATING, HAND, GLOVE], ids=["index_finger", "chain", "chain_floating", "hand", "glove"]
)


def _random_state(model: MarkerModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = model.random_configuration(rng)
    if model.floating:
        q = model.integrate(q, np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 1.0, 3), np.zeros(model.nv - 6)])
    p = model.p + rng.normal(0.0, 0.01, model.p.shape)
    p = np.clip(p, model.params.lower, model.params.upper)
    return q, p


@JACOBIAN_MODELS
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dh_dq_matches_finite_differences_on_the_manifold(model_path, seed):
    model = MarkerModel.from_yaml(model_path)
    q, p = _random_state(model, seed)
    analytic = model.dh_dq(p, q)
    numeric = np.stack(
        [
            (model.h(p, model.integrate(q, FD_STEP * e)) - model.h(p, model.integrate(q, -FD_STEP * e))) / (2 * FD_STEP)
            for e in np.eye(model.nv)
        ],
        axis=-1,
    )
    assert analytic.shape == (model.n_markers, 3, model.nv)
    assert np.abs(analytic - numeric).max() < JACOBIAN_TOL


@JACOBIAN_MODELS
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dh_dp_matches_finite_differences(model_path, seed):
    model = MarkerModel.from_yaml(model_path)
    q, p = _random_state(model, seed)
    analytic = model.dh_dp(p, q)
    numeric = np.stack(
        [(model.h(p + FD_STEP * e, q) - model.h(p - FD_STEP * e, q)) / (2 * FD_STEP) for e in np.eye(len(p))], axis=-1
    )
    assert analytic.shape == (model.n_markers, 3, len(p))
    assert np.abs(analytic - numeric).max() < JACOBIAN_TOL


def test_kinematics_matches_pinocchio_frame_placements(model_path):
    """The fast path agrees with Pinocchio's own frames (the marker links of the URDF)."""
    import pinocchio as pin

    model = MarkerModel.from_yaml(model_path)
    q, _ = _random_state(model, 5)
    positions = model.positions(q)
    pin.framesForwardKinematics(model.pin_model, model.data, q)
    world = model.base_pose()
    for i, name in enumerate(model.marker_names):
        frame_id = model.pin_model.getFrameId(f"marker_{name}")
        expected = world.act(model.data.oMf[frame_id].translation)
        assert_close(positions[i], expected, atol=1e-12)


def test_from_urdf_finds_marker_links_in_document_order():
    model = MarkerModel.from_urdf(MODELS / "chain.urdf")
    # document order of the URDF, not Pinocchio's tree order
    assert model.marker_names == ("r1", "d1", "a1", "c1", "b1")
    assert model.config.markers[1].link == "d"
    assert_close(model.config.markers[1].offset, [0.02, 0.01, -0.01])
    assert model.joint_names == ("j_rev", "j_pri", "j_cont", "j_locked")


def test_from_urdf_and_plugin_agree_on_the_index_finger():
    bare, plugin = MarkerModel.from_urdf(INDEX_FINGER_URDF), MarkerModel.from_yaml(INDEX_FINGER)
    q = plugin.random_configuration(np.random.default_rng(0))
    assert bare.marker_names == plugin.marker_names == tuple(f"m{i}" for i in range(1, 8))
    assert_close(bare.positions(q), plugin.positions(q), atol=1e-12)
    assert "index_finger" in plugin_names()


def test_segment_length_moves_its_subtree_along_the_axis():
    model = MarkerModel.from_yaml(INDEX_FINGER)
    q = model.neutral()
    before = model.positions(q)
    p = model.p.copy()
    p[model.params.index("pip_flex.length")] += 0.01
    after = model.h(p, q)
    moved = after - before
    assert_close(moved[:4], np.zeros((4, 3)), atol=1e-12)  # metacarpal and proximal markers stay
    assert_close(moved[4:], np.tile([0.01, 0.0, 0.0], (3, 1)), atol=1e-12)


def test_untracked_joints_are_held_at_zero():
    model = MarkerModel.from_yaml(MODELS / "chain.yaml")
    full = MarkerModel.from_urdf(MODELS / "chain.urdf")
    assert "j_locked" not in model.joint_names and "j_locked" in full.joint_names
    assert model.nv == full.nv - 1


def test_floating_base_is_a_free_flyer_named_base():
    model = MarkerModel.from_yaml(MODELS / "chain_floating.yaml")
    assert model.pin_model.names[1] == "base"
    assert model.nq == 7 + 4 and model.nv == 6 + 3
    assert len(model.params.names[model.params.base]) == 0


def test_tangent_names_follow_pinocchio_order_not_the_config_order():
    """Regression: the hand's `joints:` list the middle finger before the little one, Pinocchio the other way; the
    names once followed the config, so scores, plots and the .npz labelled one finger's std with another's name."""
    model = MarkerModel.from_yaml(HAND)
    assert list(model.joint_names) != sorted(model.joint_names, key=model.joint_tangent_index)  # the case at hand
    assert [model.tangent_names[model.joint_tangent_index(n)] for n in model.joint_names] == list(model.joint_names)
    assert model.tangent_names[:6] == ("base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz")
    assert len(model.tangent_names) == model.nv


def test_copies_and_pickles_compute_their_own_kinematics(model_path):
    """Regression: a deep copy once read the original's stale joint placements."""
    import copy
    import pickle

    model = MarkerModel.from_yaml(model_path)
    q, p = _random_state(model, 7)
    model.set_params(p)
    expected = model.positions(q)
    for twin in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        model.kinematics(model.neutral())  # move the original elsewhere
        assert_close(twin.positions(q), expected, atol=1e-12)


def test_a_one_joint_model_has_a_correct_jacobian():
    """Regression: Pinocchio gives data.J the shape (6,) when nv == 1."""
    model = MarkerModel.from_urdf(MODELS / "one_joint.urdf")
    q = np.array([0.3])
    analytic = model.dh_dq(model.p, q)[:, :, 0]
    numeric = (model.positions(q + FD_STEP) - model.positions(q - FD_STEP)) / (2 * FD_STEP)
    assert np.abs(analytic - numeric).max() < JACOBIAN_TOL
    assert np.abs(analytic).max() > 0.01
