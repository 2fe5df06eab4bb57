"""The marker kinematics kernel (kernels/kinematics.py): Pinocchio's placements read in place, and the positions and
Jacobians it computes from them equal to Pinocchio's own frame Jacobians."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from artic_est.body.model import MarkerModel
from artic_est.kernels.kinematics import placement_view

from conftest import assert_close


def test_placement_view_reads_data_omi_in_place(model_path) -> None:
    model = MarkerModel.from_yaml(model_path)
    pm, data = model.pin_model, pin.Data(model.pin_model)
    view, refs = placement_view(data)
    assert refs is not None and view.shape == (pm.njoints, 12)
    for q in (pin.neutral(pm), model.random_configuration(np.random.default_rng(0))):
        pin.forwardKinematics(pm, data, q)  # the view follows without a copy
        for j in range(pm.njoints):
            assert_close(view[j], np.r_[data.oMi[j].rotation.ravel(order="F"), data.oMi[j].translation], atol=0)


def test_positions_and_jacobians_are_pinocchios_frame_jacobians(model_path) -> None:
    """d position / d v of each marker is the linear part of its frame's LOCAL_WORLD_ALIGNED Jacobian, in the world."""
    model = MarkerModel.from_yaml(model_path)
    pm, data = model.pin_model, pin.Data(model.pin_model)
    q = model.random_configuration(np.random.default_rng(3))
    positions, jac = (array.copy() for array in model.kinematics(q))
    pin.computeJointJacobians(pm, data, q)
    pin.updateFramePlacements(pm, data)
    world = model.base_pose()
    for i, name in enumerate(model.marker_names):
        frame = pm.getFrameId(f"marker_{name}")
        assert_close(positions[i], world.act(data.oMf[frame].translation), atol=1e-12)
        expected = world.rotation @ pin.getFrameJacobian(pm, data, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        assert_close(jac[i], expected, atol=1e-12)
