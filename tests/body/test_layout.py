"""MarkerLayout: what it says moves each marker, against the model's own kinematics (finger, chains, the hand and glove)."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER
from hands import GLOVE, HAND


@pytest.fixture(params=[INDEX_FINGER, CHAIN, CHAIN_FLOATING, HAND, GLOVE], ids=["index_finger", "chain", "chain_floating", "hand", "glove"])
def model(request) -> MarkerModel:
    return MarkerModel.from_yaml(request.param)


def test_support_is_where_the_marker_jacobian_is_non_zero(model):
    rng = np.random.default_rng(0)
    moved = np.zeros((model.n_markers, model.nv), dtype=bool)
    for _ in range(5):  # a coordinate may leave a marker still at one pose, not at five random ones
        moved |= np.abs(model.kinematics(model.random_configuration(rng))[1]).max(axis=1) > 1e-12
    assert np.array_equal(moved, model.layout.support > 0)


def test_segment_moves_and_axes_are_what_a_longer_segment_does(model):
    layout = model.layout
    q = model.random_configuration(np.random.default_rng(1))
    before = model.positions(q)
    parent_rot = [model.data.oMi[int(j)].rotation.copy() for j in layout.segment_parent]
    base_rot = model.base_pose().rotation
    for k in range(len(layout.segment_joint)):
        p = model.p.copy()
        p[model.params.segments.start + k] += 0.01
        moved = model.h(p, q) - before
        moves = layout.segment_moves[k]
        assert np.array_equal(np.linalg.norm(moved, axis=1) > 1e-9, moves)
        world_axis = base_rot @ parent_rot[k] @ layout.segment_axis_in_parent[k]
        np.testing.assert_allclose(moved[moves], np.tile(0.01 * world_axis, (moves.sum(), 1)), atol=1e-12)


def test_each_marker_is_its_link_placement_and_offset_on_its_joint(model):
    layout = model.layout
    q = model.random_configuration(np.random.default_rng(2))
    positions = model.positions(q)
    base = model.base_pose()
    offsets = model.p[model.params.offsets].reshape(-1, 3)
    for i, j in enumerate(layout.marker_joint):
        joint = model.data.oMi[int(j)]
        local = layout.link_rot[i] @ offsets[i] + layout.link_trans[i]
        np.testing.assert_allclose(positions[i], base.act(joint.act(local)), atol=1e-12)
