"""Compiled marker kinematics: world positions and Jacobians of every marker from one Pinocchio pass.

`placement_view` lays Pinocchio's joint placements out as the kernel reads them, in place.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .jit import _jit


def placement_view(data: Any) -> tuple[np.ndarray, list | None]:
    """A (n_joints, 12) array viewing data.oMi in place (column-major rotation, translation), and the SE3 references
    the view needs kept alive; (an array to copy into, None) if the layout differs.

    Pinocchio stores oMi contiguously (96 bytes per SE3); the layout is checked here and the
    kinematics reads it with no Python call per joint. Falls back to a copy if it ever differs.
    """
    placements = data.oMi.tolist(False)
    first = placements[0].rotation
    addresses = [m.rotation.__array_interface__["data"][0] for m in placements]
    translation_offset = placements[0].translation.__array_interface__["data"][0] - addresses[0]
    contiguous = all(b - a == 96 for a, b in zip(addresses, addresses[1:]))
    if contiguous and translation_offset == 72 and first.flags["F_CONTIGUOUS"]:
        view = np.lib.stride_tricks.as_strided(first.reshape(-1, order="F"), shape=(len(placements), 12), strides=(96, 8))
        return view, placements  # keep the SE3 references alive with the view
    return np.empty((len(placements), 12)), None  # pragma: no cover - layout differs: copied in kinematics


@_jit
def marker_kinematics(
    placements: np.ndarray,
    jacobian: np.ndarray,
    marker_joint: np.ndarray,
    marker_local: np.ndarray,
    support: np.ndarray,
    rot_base: np.ndarray,
    trans_base: np.ndarray,
    positions: np.ndarray,
    jac_out: np.ndarray,
) -> None:
    """World positions and position Jacobians of every marker from one kinematics pass.

    Args:
        placements: Joint placements oMi of shape (n_joints, 12): column-major rotation, translation.
        jacobian: Pinocchio's data.J of shape (6, n_v), WORLD convention (linear first).
        marker_joint: Joint index of each marker, shape (M,).
        marker_local: Marker position in its joint's frame, shape (M, 3) [m].
        support: 1.0 where column k moves marker i, shape (M, n_v).
        rot_base: world_R_root (3, 3); trans_base: world_p_root (3,) [m] (identity for a floating base).
        positions: Output (M, 3) [m].
        jac_out: Output d position / d v of shape (M, 3, n_v), LOCAL_WORLD_ALIGNED, in [m/rad] or [-].
    """
    n_markers = marker_joint.shape[0]
    nv = jacobian.shape[1]
    for i in range(n_markers):
        pl = placements[marker_joint[i]]
        x0, x1, x2 = marker_local[i, 0], marker_local[i, 1], marker_local[i, 2]
        # root-frame position p = R x + t (R column-major in pl[0:9])
        p0 = pl[0] * x0 + pl[3] * x1 + pl[6] * x2 + pl[9]
        p1 = pl[1] * x0 + pl[4] * x1 + pl[7] * x2 + pl[10]
        p2 = pl[2] * x0 + pl[5] * x1 + pl[8] * x2 + pl[11]
        for r in range(3):
            positions[i, r] = rot_base[r, 0] * p0 + rot_base[r, 1] * p1 + rot_base[r, 2] * p2 + trans_base[r]
        for k in range(nv):
            if support[i, k] == 0.0:
                for r in range(3):
                    jac_out[i, r, k] = 0.0
                continue
            w0, w1, w2 = jacobian[3, k], jacobian[4, k], jacobian[5, k]
            # point velocity in the root frame: v + w x p
            d0 = jacobian[0, k] + w1 * p2 - w2 * p1
            d1 = jacobian[1, k] + w2 * p0 - w0 * p2
            d2 = jacobian[2, k] + w0 * p1 - w1 * p0
            for r in range(3):
                jac_out[i, r, k] = rot_base[r, 0] * d0 + rot_base[r, 1] * d1 + rot_base[r, 2] * d2
