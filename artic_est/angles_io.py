"""Results out: the angles CSV and NPZ of a Track (DESIGN.md "Results out")."""

from __future__ import annotations

import csv
import os

import numpy as np

from .errors import TrackingError
from .model import MarkerModel
from .sources.base import atomic_output
from .tracking import Track

BASE_POSE_COLUMNS = ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")
BASE_STD_COLUMNS = ("base_x_std", "base_y_std", "base_z_std", "base_rx_std", "base_ry_std", "base_rz_std")


def angle_columns(model: MarkerModel, track: Track, degrees: bool = False) -> dict[str, np.ndarray]:
    """The CSV's columns in order: time, <joint>, <joint>_std per joint, the base, nis, markers_used.

    Angles in [rad] (or [deg] with degrees), prismatic joints and base position in [m].
    """
    columns: dict[str, np.ndarray] = {"time": track.time}
    pm = model.pin_model
    values = np.array([model.joint_values(q) for q in track.q]).reshape(len(track), -1)
    for n, name in enumerate(model.joint_names):
        joint = pm.joints[pm.getJointId(name)]
        angular = model.config.urdf_info.joints[name].type != "prismatic"
        scale = np.degrees(1.0) if (degrees and angular) else 1.0
        columns[name] = values[:, n] * scale
        columns[f"{name}_std"] = track.q_std[:, joint.idx_v] * scale
    if model.floating:
        for i, name in enumerate(BASE_POSE_COLUMNS):
            columns[name] = track.q[:, i]
        for i, name in enumerate(BASE_STD_COLUMNS):
            columns[name] = track.q_std[:, i] * (np.degrees(1.0) if degrees and i >= 3 else 1.0)
    columns["nis"] = track.nis
    columns["markers_used"] = track.used.sum(axis=1)
    return columns


def write_angles_csv(path: str | os.PathLike, model: MarkerModel, track: Track, degrees: bool = False) -> None:
    """Angles CSV, one row per track row; a first line '# units: deg' when in degrees. Atomic."""
    columns = angle_columns(model, track, degrees)
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as handle:
        if degrees:
            handle.write("# units: deg\n")
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in zip(*columns.values()):
            writer.writerow([int(v) if isinstance(v, (np.integer,)) else f"{v:.9g}" for v in row])


def write_angles_npz(path: str | os.PathLike, model: MarkerModel, track: Track, degrees: bool = False) -> None:
    """The CSV's columns plus q, qd, qdd, q_std, used/gated masks and the names, as NPZ. Atomic."""
    columns = angle_columns(model, track, degrees)
    with atomic_output(path) as tmp:
        np.savez(
            tmp,
            **columns,
            q=track.q,
            qd=track.qd,
            qdd=track.qdd,
            q_std=track.q_std,
            dof=track.dof,
            used=track.used,
            gated=track.gated,
            joints=np.array(model.joint_names),
            tangent_names=np.array(model.tangent_names),
            markers=np.array(model.marker_names),
            units=np.array("deg" if degrees else "rad"),
        )


def write_angles(path: str | os.PathLike, model: MarkerModel, track: Track, degrees: bool = False) -> None:
    """Write a Track as .csv or .npz, by extension."""
    ext = os.path.splitext(str(path))[1].lower()
    if ext == ".npz":
        write_angles_npz(path, model, track, degrees)
    elif ext == ".csv":
        write_angles_csv(path, model, track, degrees)
    else:
        raise TrackingError(f"{path}: unknown angles format '{ext}'; write .csv or .npz")
