"""Geometry of the scene: transforms for cylinders and points, the fingertip marker, its 2σ ellipsoid."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..body.model import MarkerModel

Array = npt.NDArray[np.float64]

SIGMA_SCALE = 2.0
"""The uncertainty ellipsoid's semi-axes in standard deviations."""


def _translation(p: npt.ArrayLike) -> Array:
    """4x4 homogeneous translation by p (3,) [m]."""
    out = np.eye(4)
    out[:3, 3] = p
    return out


def _y_to(direction: Array) -> Array:
    """A rotation (3, 3) taking the +y axis (three.js cylinders) onto `direction` (3,)."""
    u = direction / np.linalg.norm(direction)
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), u).matrix()


def fingertip_marker(model: MarkerModel) -> int:
    """Index of the distal-most marker: deepest parent joint in the tree, then farthest from the root."""
    pm = model.pin_model
    positions = model.positions(model.neutral())
    root = model.base_pose().translation if not model.floating else model.neutral()[:3]
    depth = []
    for marker in model.config.markers:
        joint = pm.frames[pm.getFrameId(marker.link, pin.BODY)].parentJoint
        depth.append(len(pm.supports[int(joint)]))
    distance = np.linalg.norm(positions - root, axis=1)
    return int(max(range(model.n_markers), key=lambda i: (depth[i], distance[i])))


def position_covariance(jacobian: Array, cov_qq: Array) -> Array:
    """Covariance (3, 3) [m²] of a point whose Jacobian (3, nv) maps the q covariance (nv, nv)."""
    return jacobian @ cov_qq @ jacobian.T


def ellipsoid_transform(center: Array, cov: Array, n_sigma: float = SIGMA_SCALE) -> Array:
    """4x4 transform taking a unit sphere onto the n_sigma ellipsoid of a 3D covariance [m²] at center [m]."""
    eigenvalues, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    radii = n_sigma * np.sqrt(np.clip(eigenvalues, 1e-12, None))
    out = np.eye(4)
    out[:3, :3] = vectors * radii  # R · diag(radii)
    out[:3, 3] = center
    return out
