"""Where the markers and the calibrated segments sit on the kinematic tree: fixed once a model is built.

`marker_layout(pin_model, config)` gives a `MarkerLayout`, the structure both the marker
kinematics and the parameter Jacobians read (`MarkerModel.layout`): which joint carries each
marker and how its link sits there, which tangent coordinates move it, and for each segment
length its joint, the parent link's placement and the axis the length runs along.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..config import ModelConfig

Array = npt.NDArray[np.float64]


class MarkerLayout(NamedTuple):
    """The markers' and segments' places on a Pinocchio model (M markers, S segments).

    Attributes:
        marker_joint: The joint carrying each marker (M,).
        link_rot, link_trans: The marker's link placement in that joint's frame (M, 3, 3), (M, 3) [m].
        support: 1 where tangent coordinate k moves marker i (M, nv).
        segment_joint: Each segment's joint (S,), its length the offset of that joint from its parent.
        segment_parent: That joint's parent joint (S,).
        segment_parent_rot, segment_parent_trans: The parent link's placement in the parent joint's
            frame (S, 3, 3), (S, 3) [m].
        segment_axis: The unit axis the length runs along, in the parent link's frame (S, 3).
        segment_moves: True where segment k's length moves marker i (S, M).
    """

    marker_joint: npt.NDArray[np.int64]
    link_rot: Array
    link_trans: Array
    support: Array
    segment_joint: npt.NDArray[np.int64]
    segment_parent: npt.NDArray[np.int64]
    segment_parent_rot: Array
    segment_parent_trans: Array
    segment_axis: Array
    segment_moves: npt.NDArray[np.bool_]

    @property
    def segment_axis_in_parent(self) -> Array:
        """Each segment's axis in its parent joint's frame (S, 3)."""
        return np.einsum("kij,kj->ki", self.segment_parent_rot, self.segment_axis)


def marker_layout(model: pin.Model, config: ModelConfig) -> MarkerLayout:
    """The layout of `config`'s markers and segments on `model` (its tracked joints only)."""
    frames = [model.frames[model.getFrameId(marker.link, pin.BODY)] for marker in config.markers]
    marker_joint = np.array([frame.parentJoint for frame in frames], dtype=np.int64)
    support = np.zeros((len(frames), model.nv))
    for i, j in enumerate(marker_joint):
        for k in model.supports[int(j)]:
            if k > 0:
                idx, n = model.joints[k].idx_v, model.joints[k].nv
                support[i, idx : idx + n] = 1.0
    segment_joint = np.array([model.getJointId(s.joint) for s in config.segments], dtype=np.int64)
    info = config.urdf_info
    parents = [model.frames[model.getFrameId(info.joints[s.joint].parent, pin.BODY)].placement for s in config.segments]
    return MarkerLayout(
        marker_joint=marker_joint,
        link_rot=np.array([frame.placement.rotation for frame in frames]).reshape(-1, 3, 3),
        link_trans=np.array([frame.placement.translation for frame in frames]).reshape(-1, 3),
        support=support,
        segment_joint=segment_joint,
        segment_parent=np.array([model.parents[int(j)] for j in segment_joint], dtype=np.int64),
        segment_parent_rot=np.array([pl.rotation for pl in parents]).reshape(-1, 3, 3),
        segment_parent_trans=np.array([pl.translation for pl in parents]).reshape(-1, 3),
        segment_axis=np.array([s.axis for s in config.segments], dtype=float).reshape(-1, 3),
        segment_moves=np.array([[int(j) in model.supports[int(mj)] for mj in marker_joint] for j in segment_joint],
                               dtype=bool).reshape(len(segment_joint), len(frames)),
    )
