"""`artic-est export --osim`: a MarkerModel as an OpenSim model (.osim), built with the `opensim` package.

The OpenSim model has the MarkerModel's kinematics exactly, at its current parameters (a calibrated
YAML's segment lengths, marker offsets and base pose), so that the .mot files `track` writes drive it
and OpenSim's own tools (inverse kinematics, scaling, analyses) work on it:

- Bodies: one per Pinocchio joint, i.e. per moving link, named after the URDF child link (the root
  link for the base). Links on fixed or untracked (locked) joints are merged into the body they
  move with, as in Pinocchio. Each body's frame is the link's URDF frame; each has mass
  `BODY_MASS_KG` at its origin and inertia `BODY_INERTIA_KG_M2` (OpenSim needs a mass; these are
  placeholders for kinematics, not a subject's segment parameters).
- Joints, named as ours: revolute and continuous -> `PinJoint`, prismatic -> `SliderJoint`. A
  PinJoint turns about the Z axis of its two offset frames, a SliderJoint slides along their X axis:
  the child offset frame is the child link's frame turned so that Z (X) is the URDF axis, the
  parent offset frame is the joint's origin (the calibrated translation, the URDF rotation) turned
  the same way, so parent_T_child(q) = origin · exp(q · axis) as in Pinocchio.
- Coordinates, one per joint and named as it (so a .mot's columns drive them): the range is the
  joint's limits [rad] or [m] (a continuous joint's [-pi, pi]); the default value is the zero pose
  (0, inside the range). Not clamped unless asked (`clamped=True`, never a continuous joint): with
  clamped coordinates OpenSim's IK switches to its bounded optimizer, which stopped 0.3-6 deg short
  of the exact solution on the finger where the unbounded one reaches 0.001 deg.
- The base: fixed -> a `WeldJoint` named `base` from ground to the root body at world_T_root (the
  calibrated pose); floating -> a `FreeJoint` named `base` whose coordinates `base_rx, base_ry,
  base_rz` [rad] (body-fixed X-Y-Z Euler angles, R = Rx·Ry·Rz) and `base_tx, base_ty, base_tz` [m]
  (the root's origin in ground) are the .mot's columns (`opensim_files`), defaulting to the prior.
- Markers: name, body, location in the body frame [m] (the marker's offset in its link, carried
  into the body's frame).

Ground is our world frame (the recording's); gravity is OpenSim's default (-Y), irrelevant to
kinematics.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.spatial.transform import Rotation

from ..body.model import MarkerModel
from ..errors import ArticError, ConfigError
from ..sources.base import atomic_output
from .angles import check_output_path
from .opensim import BASE_ROTATION, BASE_TRANSLATION, base_euler_xyz

BODY_MASS_KG = 0.01
BODY_INERTIA_KG_M2 = 4e-7  # a 10 g solid sphere of radius 1 cm: 2/5 m r^2, about each axis
BASE_JOINT = "base"
INVALID_CHARACTERS = "\\/*+ \t\r\n"  # OpenSim's Component names may not hold these
PIN_AXIS, SLIDER_AXIS = 2, 0  # a PinJoint turns about its frames' Z, a SliderJoint slides along their X


class OsimExport(NamedTuple):
    """What `write_osim` wrote: the OpenSim component names, in model order."""

    bodies: tuple[str, ...]
    joints: tuple[str, ...]
    coordinates: tuple[str, ...]
    markers: tuple[str, ...]

    def summary(self) -> str:
        """One line: the counts."""
        return f"{len(self.bodies)} bodies, {len(self.joints)} joints, {len(self.coordinates)} coordinates, {len(self.markers)} markers"


def import_opensim() -> ModuleType:
    """The `opensim` package, or ArticError in one line saying how to install it."""
    try:
        import opensim
    except ImportError as error:
        raise ArticError(
            f"writing an OpenSim model needs OpenSim's Python package ({error}); "
            "pip install opensim (wheels for Linux and Windows, Python 3.11-3.13)"
        ) from None
    return opensim


def check_osim_path(path: str | os.PathLike) -> None:
    """ArticError unless `path` is a .osim file that can be written where it is (checked before any work)."""
    if Path(path).suffix.lower() != ".osim":
        raise ArticError(f"{path}: an OpenSim model file ends in .osim; give e.g. model.osim")
    if os.path.isdir(path):
        raise ArticError(f"{path}: is a folder; give a file name such as model.osim")
    folder = check_output_path(path)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ArticError(f"{path}: folder {folder} is not writable; choose another folder")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ArticError(f"{path}: the file exists and is not writable; remove it or choose another name")


def _vec3(osim: ModuleType, x: npt.ArrayLike) -> Any:
    a, b, c = (float(v) for v in np.asarray(x, dtype=float))
    return osim.Vec3(a, b, c)


def _euler_xyz(rotation: npt.ArrayLike) -> np.ndarray:
    """Body-fixed X-Y-Z Euler angles [rad] (3,) of a rotation matrix (OpenSim's frame orientation)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: the angles still give the matrix exactly
        return Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_euler("XYZ")


def _turned_to(axis: np.ndarray, along: int) -> np.ndarray:
    """A rotation (3, 3) taking unit vector e_along onto `axis` (the shortest turn)."""
    unit = np.eye(3)[along]
    return pin.Quaternion.FromTwoVectors(unit, axis / np.linalg.norm(axis)).matrix()


def _joint_axis(model: MarkerModel, data: Any, j: int) -> tuple[str, np.ndarray]:
    """('revolute' or 'prismatic', unit axis (3,) in the joint's frame) of Pinocchio joint j, from its motion subspace.

    `data` is Pinocchio data after forward kinematics (the subspace of these joints is constant).
    """
    subspace = np.asarray(data.joints[j].S).reshape(6, -1)
    name = model.pin_model.names[j]
    if subspace.shape[1] != 1:
        raise ConfigError(f"{model.config.urdf}: joint '{name}' has {subspace.shape[1]} degrees of freedom; "
                          "the OpenSim export takes revolute, continuous and prismatic joints only")
    linear, angular = subspace[:3, 0], subspace[3:, 0]
    if np.linalg.norm(angular) > 1e-12:
        return "revolute", angular / np.linalg.norm(angular)
    return "prismatic", linear / np.linalg.norm(linear)


def _body_names(model: MarkerModel) -> list[str]:
    """Name of the body of each Pinocchio joint (0: the fixed root, or ground under a floating base)."""
    pm, info = model.pin_model, model.config.urdf_info
    names = ["ground" if model.floating else model.config.base.link]
    for j in range(1, pm.njoints):
        name = pm.names[j]
        names.append(model.config.base.link if model.floating and j == 1 else info.joints[name].child)
    return names


def _check_names(model: MarkerModel, body_names: list[str]) -> None:
    """ConfigError naming the first link, joint or marker name OpenSim cannot take (checked before OpenSim sees it)."""
    where = model.config.source or model.config.urdf
    links = body_names[int(model.floating):]  # a floating base's joint 0 is ground itself
    kinds = [("link", n) for n in links]
    kinds += [("joint", n) for n in model.joint_names] + [("marker", n) for n in model.marker_names]
    for kind, name in kinds:
        bad = sorted({c for c in name if c in INVALID_CHARACTERS})
        if not name or bad:
            raise ConfigError(f"{where}: {kind} '{name}' has characters OpenSim refuses in a name ({bad or 'empty'}); "
                              "rename it with letters, digits, '_' or '-'")
    if "ground" in links:
        raise ConfigError(f"{where}: link 'ground' clashes with OpenSim's ground frame; rename the link")
    clash = set(model.joint_names) & set(BASE_ROTATION + BASE_TRANSLATION) if model.floating else set()
    if clash:
        raise ConfigError(f"{where}: joint '{sorted(clash)[0]}' clashes with the floating base's coordinate of that name; rename the joint")


def build_osim(
    model: MarkerModel, mass_kg: float = BODY_MASS_KG, inertia_kg_m2: float = BODY_INERTIA_KG_M2, clamped: bool = False
) -> tuple[Any, OsimExport]:
    """The OpenSim model (an `opensim.Model`, its system initialised) of `model` at its current parameters.

    Args:
        model: The body; its current parameters `p` (e.g. a calibrated YAML's) are exported.
        mass_kg: Mass of every body [kg], at the body's origin.
        inertia_kg_m2: Principal moment of inertia of every body about each axis [kg m^2].
        clamped: Clamp the bounded coordinates to their range (OpenSim's `clamped`).

    Returns:
        (the opensim.Model, the names of its components).

    Raises:
        ArticError: opensim is missing, or the model has a joint or a name OpenSim cannot take.
    """
    osim = import_opensim()
    if not (mass_kg > 0 and inertia_kg_m2 > 0):
        raise ArticError(f"mass {mass_kg} kg and inertia {inertia_kg_m2} kg m^2 must be positive; OpenSim needs them")
    pm, table = model.pin_model, model.joint_table
    body_names = _body_names(model)
    _check_names(model, body_names)
    out = osim.Model()
    out.setName(model.config.name)
    out.set_credits(f"exported by artic-est from {model.config.source or model.config.urdf}")
    data = pm.createData()
    pin.forwardKinematics(pm, data, pin.neutral(pm))
    bodies: list[Any] = [out.getGround()] if model.floating else []
    joints: list[str] = []
    coordinates: list[str] = []

    def add_body(name: str) -> Any:
        body = osim.Body(name, mass_kg, osim.Vec3(0), osim.Inertia(inertia_kg_m2))
        out.addBody(body)
        bodies.append(body)
        return body

    if not model.floating:  # the root body welded to ground at world_T_root
        pose = model.base_pose()
        name = BASE_JOINT if BASE_JOINT not in model.joint_names else f"{BASE_JOINT}_weld"
        root = add_body(body_names[0])
        out.addJoint(osim.WeldJoint(name, out.getGround(), _vec3(osim, pose.translation), _vec3(osim, _euler_xyz(pose.rotation)),
                                    root, osim.Vec3(0), osim.Vec3(0)))
        joints.append(name)
    for j in range(1, pm.njoints):
        name = pm.names[j]
        parent = bodies[pm.parents[j]]
        child = add_body(body_names[j])
        if model.floating and j == 1:
            joint = osim.FreeJoint(BASE_JOINT, parent, child)
            q0 = model.neutral()
            defaults = np.r_[base_euler_xyz(q0[None, 3:7])[0], q0[:3]]
            for i, coordinate_name in enumerate(BASE_ROTATION + BASE_TRANSLATION):  # FreeJoint's order: rotations first
                coordinate = joint.upd_coordinates(i)
                coordinate.setName(coordinate_name)
                coordinate.setDefaultValue(float(defaults[i]))
                coordinates.append(coordinate_name)
        else:
            kind, axis = _joint_axis(model, data, j)
            turn = _turned_to(axis, PIN_AXIS if kind == "revolute" else SLIDER_AXIS)
            origin = pm.jointPlacements[j]
            kinds = osim.PinJoint if kind == "revolute" else osim.SliderJoint
            joint = kinds(name, parent, _vec3(osim, origin.translation), _vec3(osim, _euler_xyz(origin.rotation @ turn)),
                          child, osim.Vec3(0), _vec3(osim, _euler_xyz(turn)))
            coordinate = joint.upd_coordinates(0)
            coordinate.setName(name)
            row = table.index(name)
            continuous = bool(table.continuous[row])
            lower, upper = (-np.pi, np.pi) if continuous else (table.lower[row], table.upper[row])
            bounded = bool(np.isfinite(lower) and np.isfinite(upper))
            if bounded:
                coordinate.setRangeMin(float(lower))
                coordinate.setRangeMax(float(upper))
                coordinate.setDefaultValue(float(np.clip(0.0, lower, upper)))
            coordinate.setDefaultClamped(clamped and bounded and not continuous)
            coordinates.append(name)
        out.addJoint(joint)
        joints.append(joint.getName())

    offsets = model.p[model.params.offsets].reshape(model.n_markers, 3)
    for marker, offset in zip(model.config.markers, offsets):
        frame = pm.frames[pm.getFrameId(marker.link, pin.BODY)]
        out.addMarker(osim.Marker(marker.name, bodies[frame.parentJoint], _vec3(osim, frame.placement.act(offset))))
    try:
        out.finalizeConnections()
        out.initSystem()
    except RuntimeError as error:
        first = next((line.strip() for line in str(error).splitlines() if line.strip()), "unknown error")
        raise ArticError(f"{model.config.source or model.config.urdf}: OpenSim refuses the exported model ({first}); "
                         "rename the link, joint or marker it names") from None
    names = OsimExport(tuple(b.getName() for b in bodies[1 if model.floating else 0:]), tuple(joints), tuple(coordinates),
                       model.marker_names)
    return out, names


def write_osim(
    model: MarkerModel, path: str | os.PathLike, mass_kg: float = BODY_MASS_KG, inertia_kg_m2: float = BODY_INERTIA_KG_M2,
    clamped: bool = False,
) -> OsimExport:
    """Write `model` (at its current parameters) as an OpenSim model file, atomically (see the module doc).

    Args:
        model: The body.
        path: The .osim file to write; replaced only once complete.
        mass_kg: Mass of every body [kg].
        inertia_kg_m2: Principal moment of inertia of every body [kg m^2].
        clamped: Clamp the bounded coordinates to their range.

    Returns:
        The names of the bodies, joints, coordinates and markers written.

    Raises:
        ArticError: a bad path, opensim missing, or a model OpenSim cannot take; one line, no file left.
    """
    check_osim_path(path)
    out, names = build_osim(model, mass_kg, inertia_kg_m2, clamped)
    with atomic_output(path) as tmp:
        if out.printToXML(tmp) is False or not os.path.isfile(tmp):
            raise ArticError(f"{path}: OpenSim could not write the model; check the folder")
    return names
