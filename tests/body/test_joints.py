"""JointTable: one row per tracked joint, frozen, in agreement with Pinocchio's model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import yaml

from artic_est.body.joints import DISPLAY, JointTable
from artic_est.body.model import MarkerModel
from artic_est.tracking.ekf import joint_limits, max_variances

from conftest import assert_close

ARM_URDF = """<?xml version="1.0"?>
<robot name="arm">
  <link name="root"/><link name="l1"/><link name="l2"/><link name="l3"/>
  <joint name="shoulder" type="revolute"><parent link="root"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-1.5" upper="2.0" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="l1"/><child link="l2"/><origin xyz="0.1 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-0.02" upper="0.05" effort="1" velocity="1"/></joint>
  <joint name="spin" type="continuous"><parent link="l2"/><child link="l3"/><origin xyz="0.05 0 0"/><axis xyz="0 1 0"/></joint>
  <link name="marker_r"/><joint name="mr" type="fixed"><parent link="root"/><child link="marker_r"/><origin xyz="0.02 0 0"/></joint>
  <link name="marker_a"/><joint name="ma" type="fixed"><parent link="l1"/><child link="marker_a"/><origin xyz="0.02 0.01 0"/></joint>
  <link name="marker_b"/><joint name="mb" type="fixed"><parent link="l2"/><child link="marker_b"/><origin xyz="0 0.02 0.01"/></joint>
  <link name="marker_c"/><joint name="mc" type="fixed"><parent link="l3"/><child link="marker_c"/><origin xyz="0.01 0 0.02"/></joint>
</robot>
"""


@pytest.fixture(scope="module", params=["index_finger", "hand"])
def plugin(request) -> MarkerModel:
    return MarkerModel.from_plugin(request.param)


def _arm(tmp_path, mode: str = "fixed", joints: list[str] | None = None) -> MarkerModel:
    """The arm (revolute, prismatic, continuous), its joints listed out of the tree's order by default."""
    (tmp_path / "arm.urdf").write_text(ARM_URDF)
    config = {"urdf": "arm.urdf", "base": {"mode": mode}, "joints": joints or ["spin", "slide", "shoulder"]}
    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(config))
    return MarkerModel.from_yaml(tmp_path / "arm.yaml")


def assert_agrees_with_pinocchio(model: MarkerModel) -> None:
    """Every row matches Pinocchio's joint of that name: indices, widths, limits (±inf for a continuous joint)."""
    table, pm = model.joint_table, model.pin_model
    assert table.names == model.joint_names and len(table) == len(model.joint_names)
    for n, name in enumerate(table.names):
        joint = pm.joints[pm.getJointId(name)]
        assert (table.q_index[n], table.v_index[n], table.nq[n], table.nv[n]) == (joint.idx_q, joint.idx_v, joint.nq, joint.nv)
        assert table.kinds[n] == model.config.urdf_info.joints[name].type
        assert table.continuous[n] == (joint.nq == 2) == (table.kinds[n] == "continuous")
        assert table.prismatic[n] == (joint.shortname().startswith("JointModelP"))
        assert table.units[n] == ("m" if table.prismatic[n] else "rad")
        assert (table.display_scale[n], table.display_units[n]) == DISPLAY[table.units[n]]
        if table.continuous[n]:
            assert (table.lower[n], table.upper[n], table.span[n]) == (-np.inf, np.inf, 2 * np.pi)
            assert table.max_variance[n] == pytest.approx(np.pi**2, rel=1e-15)
        else:
            i = joint.idx_q
            assert (table.lower[n], table.upper[n]) == (pm.lowerPositionLimit[i], pm.upperPositionLimit[i])
            assert table.span[n] == pm.upperPositionLimit[i] - pm.lowerPositionLimit[i]
            assert table.max_variance[n] == (table.span[n] / 2) ** 2


def test_the_plugins_tables_agree_with_pinocchio(plugin):
    assert_agrees_with_pinocchio(plugin)
    table = plugin.joint_table
    assert set(table.kinds) == {"revolute"} and set(table.display_units) == {"deg"}
    assert np.all(np.isfinite(table.lower)) and np.all(table.span > 0)
    first = 6 if plugin.floating else 0
    assert_close(np.sort(table.v_index), np.arange(first, plugin.nv), atol=0)  # every joint coordinate once, after the base


def test_a_prismatic_and_a_continuous_joint(tmp_path):
    model = _arm(tmp_path)
    assert_agrees_with_pinocchio(model)
    table = model.joint_table
    assert table.names == ("spin", "slide", "shoulder")  # the config's order, not the tree's
    assert table.kinds == ("continuous", "prismatic", "revolute")
    assert table.units == ("rad", "m", "rad") and table.display_units == ("deg", "mm", "deg")
    assert table.q_index.tolist() == [2, 1, 0] and table.v_index.tolist() == [2, 1, 0] and table.nq.tolist() == [2, 1, 1]
    assert_close(table.lower, [-np.inf, -0.02, -1.5], atol=0)
    assert_close(table.upper, [np.inf, 0.05, 2.0], atol=0)
    assert_close(table.span, [2 * np.pi, 0.07, 3.5], atol=1e-15)
    assert_close(table.display_scale, [180 / np.pi, 1000.0, 180 / np.pi], atol=0)


def test_floating_base_is_not_a_row(tmp_path):
    model = _arm(tmp_path, mode="floating", joints=["slide", "spin"])
    assert_agrees_with_pinocchio(model)
    assert model.joint_table.q_index.tolist() == [7, 8] and model.joint_table.v_index.tolist() == [6, 7]
    assert_close(max_variances(model), [np.inf] * 3 + [np.pi**2] * 3 + [0.035**2, np.pi**2], atol=1e-15)


def test_values_are_the_tangent_coordinates_from_zero(tmp_path):
    """values(q ⊕ v) = v for |v| < π: a continuous joint's angle from its (cos, sin), the others their coordinate."""
    model = _arm(tmp_path)
    table = model.joint_table
    v = np.array([0.3, -0.01, 2.5])  # tangent order: shoulder, slide, spin
    q = pin.integrate(model.pin_model, model.neutral(), v)
    assert_close(table.values(q), v[table.v_index], atol=1e-12)
    assert_close(model.joint_values(q), v[table.v_index], atol=1e-12)
    qs = np.stack([q, model.neutral()])
    assert_close(table.values(qs), [v[table.v_index], np.zeros(3)], atol=1e-12)  # a batch (N, nq) -> (N, J)


def test_the_filter_reads_its_limits_and_caps_from_the_table(tmp_path):
    model = _arm(tmp_path)
    q_index, v_index, lower, upper = joint_limits(model)
    assert q_index.tolist() == [1, 0] and v_index.tolist() == [1, 0]  # the continuous joint has no limits
    assert_close(lower, [-0.02, -1.5], atol=0)
    assert_close(upper, [0.05, 2.0], atol=0)
    assert all(a.flags.writeable for a in (q_index, v_index, lower, upper))  # the compiled kernels get fresh arrays
    assert_close(max_variances(model), [1.75**2, 0.035**2, np.pi**2], atol=1e-15)


def test_the_table_is_frozen_and_built_once(tmp_path):
    model = _arm(tmp_path)
    table = model.joint_table
    assert model.joint_table is table
    with pytest.raises(dataclasses.FrozenInstanceError):
        table.lower = np.zeros(3)
    for field in dataclasses.fields(JointTable):
        value = getattr(table, field.name)
        if isinstance(value, np.ndarray):
            with pytest.raises(ValueError):
                value[0] = value[0]
        else:
            assert isinstance(value, tuple)
    assert model.with_params(model.p).joint_table is not table  # a new model, its own table


def test_index_names_the_tracked_joints(tmp_path):
    table = _arm(tmp_path).joint_table
    assert table.index("slide") == 1
    with pytest.raises(ValueError, match=r"'elbow' is not a tracked joint; tracked joints: \['spin', 'slide', 'shoulder'\]"):
        table.index("elbow")


def test_random_configurations_stay_inside_the_table_limits(tmp_path):
    model = _arm(tmp_path)
    table = model.joint_table
    rng = np.random.default_rng(0)
    values = np.array([table.values(model.random_configuration(rng, margin=0.1)) for _ in range(200)])
    one = ~table.continuous
    assert np.all(values[:, one] >= table.lower[one] + 0.1 * table.span[one])
    assert np.all(values[:, one] <= table.upper[one] - 0.1 * table.span[one])
