"""The scene's geometry (viz/geometry.py): the fingertip, its position covariance, the 2σ ellipsoid."""

from __future__ import annotations

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.viz.geometry import ellipsoid_transform, fingertip_marker, position_covariance

from conftest import INDEX_FINGER, assert_close


def test_ellipsoid_semi_axes_are_two_sigma() -> None:
    cov = np.diag([1e-6, 4e-6, 9e-6])
    transform = ellipsoid_transform(np.array([1.0, 2.0, 3.0]), cov)
    assert_close(sorted(np.linalg.norm(transform[:3, :3], axis=0)), [2e-3, 4e-3, 6e-3], atol=1e-12)
    assert np.linalg.det(transform[:3, :3]) > 0

def test_the_fingertip_is_the_deepest_marker_then_the_farthest(model_path) -> None:
    model = MarkerModel.from_yaml(model_path)
    tip = fingertip_marker(model)
    pm = model.pin_model
    depth = [len(pm.supports[int(pm.frames[pm.getFrameId(m.link)].parentJoint)]) for m in model.config.markers]
    assert depth[tip] == max(depth)
    assert MarkerModel.from_yaml(INDEX_FINGER).marker_names[fingertip_marker(MarkerModel.from_yaml(INDEX_FINGER))] == "m7"


def test_an_ellipsoid_of_a_rotated_covariance_maps_the_unit_sphere_onto_it() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3)) * 1e-3
    cov = a @ a.T  # full, positive definite
    transform = ellipsoid_transform(np.zeros(3), cov, n_sigma=3.0)
    shape = transform[:3, :3]
    assert_close(shape @ shape.T, 9.0 * cov, atol=1e-15)
    assert np.linalg.det(shape) > 0  # a rotation and a scaling, never a reflection


def test_position_covariance_is_j_p_jt() -> None:
    jacobian = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    cov_qq = np.diag([1e-4, 4e-4])
    assert_close(position_covariance(jacobian, cov_qq), jacobian @ cov_qq @ jacobian.T, atol=0)
    assert_close(np.diag(position_covariance(jacobian, cov_qq)), [1e-4, 1.6e-3, 5e-4], atol=1e-18)
