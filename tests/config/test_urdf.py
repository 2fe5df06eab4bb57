"""The URDF reader (urdf.py): the repo's URDFs against their plugins, defaults, and bad files refused with the fix."""

from __future__ import annotations

import pytest

from artic_est.body.model import MarkerModel
from artic_est.config.urdf import read_urdf
from artic_est.errors import ConfigError

from conftest import INDEX_FINGER_URDF, ROOT, assert_close


def write_urdf(folder, body: str):
    """A URDF file robot.urdf in folder whose <robot> element holds `body`."""
    path = folder / "robot.urdf"
    path.write_text(f"<?xml version='1.0'?><robot name='test'>{body}</robot>")
    return path


@pytest.mark.parametrize("plugin", ["index_finger", "hand"])
def test_each_repo_urdf_holds_its_plugins_markers_joints_and_root(plugin):
    """urdf/<plugin>.urdf and plugins/<plugin>/model.yaml describe one body: the same markers, links and offsets."""
    info = read_urdf(ROOT / "urdf" / f"{plugin}.urdf")
    model = MarkerModel.from_plugin(plugin)
    assert info.root == model.config.base.link
    assert [(name, link) for name, link, _ in info.marker_links] == [(m.name, m.link) for m in model.config.markers]
    assert_close([offset for *_, offset in info.marker_links], [m.offset for m in model.config.markers], atol=1e-12)
    assert set(info.movable_joints) == set(model.joint_names)
    assert all(info.joints[name].type == "revolute" for name in info.movable_joints)
    assert all(info.joints[f"marker_{name}_joint"].type == "fixed" for name, _, _ in info.marker_links)


def test_index_finger_links_joints_origins_and_axes():
    info = read_urdf(INDEX_FINGER_URDF)
    assert info.path == INDEX_FINGER_URDF
    assert info.links[:5] == ("metacarpal", "mcp_saddle", "proximal", "intermediate", "distal")  # document order
    assert info.movable_joints == ("mcp_abd", "mcp_flex", "pip_flex", "dip_flex")
    pip = info.joints["pip_flex"]
    assert (pip.type, pip.parent, pip.child) == ("revolute", "proximal", "intermediate")
    assert (pip.xyz, pip.rpy, pip.axis) == ((0.045, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    assert info.joints["mcp_abd"].axis == (0.0, 0.0, 1.0)
    assert info.marker_links[-1] == ("m7", "distal", (0.015, 0.0, 0.006))


def test_defaults_joint_kinds_and_what_counts_as_a_marker(tmp_path):
    """No <origin>: zero xyz and rpy; no <axis>: x (URDF's default); a marker is a `marker_` link on a fixed joint."""
    path = write_urdf(
        tmp_path,
        "<link name='base'/><link name='slider'/><link name='wheel'/><link name='free'/><link name='marker_w'/><link name='tip'/>"
        "<joint name='slide' type='prismatic'><parent link='base'/><child link='slider'/>"
        "<limit lower='0' upper='1' effort='1' velocity='1'/></joint>"
        "<joint name='spin' type='continuous'><parent link='slider'/><child link='wheel'/>"
        "<origin xyz='0.1 0 0' rpy='0 0 1.5'/><axis xyz='0 0 1'/></joint>"
        "<joint name='loose' type='floating'><parent link='base'/><child link='free'/></joint>"
        "<joint name='w' type='fixed'><parent link='wheel'/><child link='marker_w'/><origin xyz='0.01 -0.02 3e-3'/></joint>"
        "<joint name='t' type='fixed'><parent link='wheel'/><child link='tip'/></joint>",
    )
    info = read_urdf(path)
    slide = info.joints["slide"]
    assert (slide.xyz, slide.rpy, slide.axis) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert info.joints["spin"].rpy == (0.0, 0.0, 1.5)
    assert info.movable_joints == ("slide", "spin")  # not the floating or fixed ones
    assert info.root == "base"
    assert info.marker_links == (("w", "wheel", (0.01, -0.02, 0.003)),)  # 'tip' is no marker: its name says so


BAD_URDFS = {
    "not a robot": ("<?xml version='1.0'?><model name='x'/>", ["root element is <model>, not <robot>"]),
    "no link": ("<robot name='x'/>", ["URDF has no <link>; add at least one link"]),
    "two roots": ("<robot name='x'><link name='a'/><link name='b'/></robot>", ["exactly one root link, found ['a', 'b']"]),
    "joint without child": (
        "<robot name='x'><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/></joint></robot>",
        ["joint 'j' lacks <parent> or <child>"],
    ),
    "origin of two numbers": (
        "<robot name='x'><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/><child link='b'/>"
        "<origin xyz='0 1'/></joint></robot>",
        ["joint 'j' origin xyz", "'0 1' has 2 numbers; write three"],
    ),
    "axis not numbers": (
        "<robot name='x'><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/><child link='b'/>"
        "<axis xyz='x y z'/></joint></robot>",
        ["joint 'j' axis", "'x y z' is not three numbers; write e.g. '0 0 0'"],
    ),
}


@pytest.mark.parametrize("case", BAD_URDFS, ids=list(BAD_URDFS))
def test_bad_urdf_gives_one_line_naming_the_file_and_the_fix(tmp_path, case):
    text, fragments = BAD_URDFS[case]
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(ConfigError) as error:
        read_urdf(path)
    message = str(error.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    for fragment in fragments:
        assert fragment in message, message


def test_a_marker_link_on_a_moving_joint_is_refused(tmp_path):
    """A `marker_*` link must hang on a fixed joint; on a revolute one it used to stop being a marker, silently."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(
        "<robot name='arm'><link name='base'/><link name='upper'/><link name='marker_tip'/>"
        "<joint name='shoulder' type='revolute'><parent link='base'/><child link='upper'/><axis xyz='0 0 1'/>"
        "<limit lower='-1' upper='1' effort='1' velocity='1'/></joint>"
        "<joint name='tip_joint' type='revolute'><parent link='upper'/><child link='marker_tip'/><origin xyz='0.1 0 0'/>"
        "<axis xyz='0 0 1'/><limit lower='-1' upper='1' effort='1' velocity='1'/></joint></robot>"
    )
    with pytest.raises(ConfigError) as error:
        read_urdf(urdf)
    message = str(error.value)
    assert "link 'marker_tip' is a marker" in message and "revolute joint 'tip_joint'" in message and "\n" not in message
