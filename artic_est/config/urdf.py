"""Reading the structure of a URDF (links, joints, root, marker links) for validation and defaults."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError

MARKER_PREFIX = "marker_"
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: its type, parent and child link, origin xyz [m] / rpy [rad] and unit axis."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]


@dataclass(frozen=True)
class UrdfInfo:
    """The structure of a URDF file.

    Attributes:
        path: The file.
        links: Link names in document order.
        joints: Joints by name, in document order.
        root: The one link that is nobody's child.
        marker_links: (marker name, parent link, offset (3,) [m]) for every `marker_<name>` link
            attached by a fixed joint, in document order.
    """

    path: Path
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]
    root: str
    marker_links: tuple[tuple[str, str, tuple[float, float, float]], ...]

    @property
    def movable_joints(self) -> tuple[str, ...]:
        """Names of the revolute, continuous and prismatic joints, in document order."""
        return tuple(n for n, j in self.joints.items() if j.type in MOVABLE_TYPES)


def _vector(text: str | None, path: Path, what: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
    if text is None:
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise ConfigError(f"{path}: {what}: '{text}' is not three numbers; write e.g. '0 0 0'") from None
    if len(values) != 3:
        raise ConfigError(f"{path}: {what}: '{text}' has {len(values)} numbers; write three")
    return values  # the length check narrows it to three


def read_urdf(path: str | Path) -> UrdfInfo:
    """Parse the kinematic structure of a URDF file; raise ConfigError naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such URDF file; check the path (relative paths in a config are relative to the config file)")
    try:
        robot = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(f"{path}: URDF is not valid XML ({exc}); fix the file") from None
    if robot.tag != "robot":
        raise ConfigError(f"{path}: root element is <{robot.tag}>, not <robot>; this is not a URDF")
    links = tuple(link.get("name", "") for link in robot.findall("link"))
    if not links:
        raise ConfigError(f"{path}: URDF has no <link>; add at least one link")
    joints: dict[str, UrdfJoint] = {}
    for element in robot.findall("joint"):
        name = element.get("name", "")
        parent, child = element.find("parent"), element.find("child")
        if parent is None or child is None:
            raise ConfigError(f"{path}: joint '{name}' lacks <parent> or <child>; give both links")
        origin = element.find("origin")
        axis = element.find("axis")
        joints[name] = UrdfJoint(
            name=name,
            type=element.get("type", ""),
            parent=parent.get("link", ""),
            child=child.get("link", ""),
            xyz=_vector(None if origin is None else origin.get("xyz"), path, f"joint '{name}' origin xyz", (0.0, 0.0, 0.0)),
            rpy=_vector(None if origin is None else origin.get("rpy"), path, f"joint '{name}' origin rpy", (0.0, 0.0, 0.0)),
            axis=_vector(None if axis is None else axis.get("xyz"), path, f"joint '{name}' axis", (1.0, 0.0, 0.0)),
        )
    children = {j.child for j in joints.values()}
    roots = [link for link in links if link not in children]
    if len(roots) != 1:
        raise ConfigError(f"{path}: URDF must have exactly one root link, found {roots}; connect the tree")
    joint_of_child = {j.child: j for j in joints.values()}
    marker_links = []
    for link in links:
        joint = joint_of_child.get(link)
        if link.startswith(MARKER_PREFIX) and joint is not None:
            if joint.type != "fixed":
                raise ConfigError(
                    f"{path}: link '{link}' is a marker (its name starts with '{MARKER_PREFIX}') but hangs on the {joint.type} "
                    f"joint '{joint.name}'; make that joint fixed, or rename the link"
                )
            marker_links.append((link[len(MARKER_PREFIX):], joint.parent, joint.xyz))
    return UrdfInfo(path, links, joints, roots[0], tuple(marker_links))

