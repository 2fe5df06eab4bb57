"""OpenSim's text formats: a Track as a motion file (.mot) or a storage file (.sto).

Both are the tab-separated text that OpenSim's `Storage` writes and `TimeSeriesTable` /
`Storage` read: a header (the trial's name alone on the first line, then `version=1`,
`nRows=<rows>`, `nColumns=<columns, time included>`, `inDegrees=yes`, `endheader`), a row of
column labels starting with `time`, then one row per Track row.

Units: time in [s]; every angle in [deg] (revolute and continuous joints, the base's rotation);
prismatic joints and the base's position stay in [m], as OpenSim's translational coordinates do.

A floating base is written first, as OpenSim's `FreeJoint` orders its coordinates:
`base_rx, base_ry, base_rz` are body-fixed (intrinsic) X-Y-Z Euler angles [deg], the base's
orientation in the world being R = Rx(base_rx) · Ry(base_ry) · Rz(base_rz) (scipy's "XYZ"), computed
from the quaternion q[3:7] (Pinocchio's order x, y, z, w) and unwrapped over time so that no row
jumps by 360 deg (base_ry stays within ±90 deg); `base_tx, base_ty, base_tz` are the base's origin in
the world frame [m]. Non-finite values are written `nan` / `inf`: OpenSim's `TimeSeriesTable`
reads them as NaN, its legacy `Storage` as 0.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from ..body.model import MarkerModel
from ..sources.base import atomic_output
from ..tracking.recording import Track
from .angles import angle_columns

BASE_TRANSLATION = ("base_tx", "base_ty", "base_tz")
BASE_ROTATION = ("base_rx", "base_ry", "base_rz")


def base_euler_xyz(quaternions: npt.ArrayLike) -> np.ndarray:
    """Body-fixed X-Y-Z Euler angles [rad] (K, 3) of quaternions (K, 4) in x, y, z, w order, unwrapped over K."""
    angles = Rotation.from_quat(np.asarray(quaternions, dtype=float)).as_euler("XYZ")
    return np.unwrap(angles, axis=0)


def euler_xyz_from_body_rate(angles: npt.ArrayLike) -> np.ndarray:
    """(K, 3, 3) matrices G with d(angles) = G · ω, ω the body-frame rotation (Pinocchio's local tangent).

    `angles` (K, 3) are body-fixed X-Y-Z Euler angles [rad]; G is infinite at gimbal lock (cos ry = 0).
    """
    a = np.asarray(angles, dtype=float).reshape(-1, 3)
    sb, cb, sc, cc = np.sin(a[:, 1]), np.cos(a[:, 1]), np.sin(a[:, 2]), np.cos(a[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.zeros((len(a), 3, 3))
        g[:, 0, 0], g[:, 0, 1] = cc / cb, -sc / cb
        g[:, 1, 0], g[:, 1, 1] = sc, cc
        g[:, 2, 0], g[:, 2, 1], g[:, 2, 2] = -sb * cc / cb, sb * sc / cb, 1.0
    return g


def base_columns(track: Track, with_std: bool = False) -> dict[str, np.ndarray]:
    """A floating base's columns: base_tx..tz [m] (world frame), base_rx..rz [deg] (body-fixed XYZ).

    With `with_std`, each is followed by its `_std` (same unit), propagated to first order from the
    tangent covariance q_cov[:, :6, :6] (local frame: world translation std from R · Σ · Rᵀ, Euler
    angle std from G · Σ · Gᵀ, see `euler_xyz_from_body_rate`).
    """
    angles = base_euler_xyz(track.q[:, 3:7])
    values = np.c_[track.q[:, :3], np.degrees(angles)]
    names = BASE_TRANSLATION + BASE_ROTATION
    if not with_std:
        return {name: values[:, i] for i, name in enumerate(names)}
    rotation = Rotation.from_quat(track.q[:, 3:7]).as_matrix()
    gain = euler_xyz_from_body_rate(angles)
    cov = track.q_cov[:, :6, :6]
    with np.errstate(invalid="ignore"):
        var_t = np.einsum("kij,kjl,kil->ki", rotation, cov[:, :3, :3], rotation)
        var_r = np.einsum("kij,kjl,kil->ki", gain, cov[:, 3:, 3:], gain)
    stds = np.c_[np.sqrt(np.abs(var_t)), np.degrees(np.sqrt(np.abs(var_r)))]
    columns: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):
        columns[name], columns[f"{name}_std"] = values[:, i], stds[:, i]
    return columns


def motion_columns(model: MarkerModel, track: Track) -> dict[str, np.ndarray]:
    """The .mot's columns in order: time [s], the floating base (if any), one per tracked joint [deg or m]."""
    angles = angle_columns(model, track, degrees=True)
    columns = {"time": track.time}
    if model.floating:
        columns |= base_columns(track)
    return columns | {name: angles[name] for name in model.joint_names}


def storage_columns(model: MarkerModel, track: Track) -> dict[str, np.ndarray]:
    """The .sto's columns: the .mot's with `<name>_std` after each value (same unit), then nis and markers_used."""
    angles = angle_columns(model, track, degrees=True)
    columns = {"time": track.time}
    if model.floating:
        columns |= base_columns(track, with_std=True)
    for name in model.joint_names:
        columns[name], columns[f"{name}_std"] = angles[name], angles[f"{name}_std"]
    return columns | {"nis": angles["nis"], "markers_used": angles["markers_used"]}


def opensim_header(name: str, n_rows: int, n_columns: int) -> str:
    """The header block, `endheader` line included; `n_columns` counts the time column."""
    name = " ".join(str(name).split()).replace("=", "_") or "artic-est"  # one line, not a key=value
    return f"{name}\nversion=1\nnRows={n_rows}\nnColumns={n_columns}\ninDegrees=yes\nendheader\n"


def write_table(path: str | os.PathLike, columns: dict[str, np.ndarray], name: str | None = None) -> None:
    """Write columns (each (K,)) as an OpenSim text table at `path`, atomically; `name` defaults to the file's stem."""
    rows = len(columns["time"])
    text = [opensim_header(Path(path).stem if name is None else name, rows, len(columns)), "\t".join(columns) + "\n"]
    cells = [[str(v) for v in c] if np.issubdtype(c.dtype, np.integer) else [f"{v:.10g}" for v in c] for c in columns.values()]
    text.extend("\t".join(row) + "\n" for row in zip(*cells))
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as handle:
        handle.write("".join(text))


def write_mot(path: str | os.PathLike, model: MarkerModel, track: Track, name: str | None = None) -> None:
    """Write a Track as an OpenSim motion file (.mot): time, base pose, joint values (see module doc)."""
    write_table(path, motion_columns(model, track), name)


def write_sto(path: str | os.PathLike, model: MarkerModel, track: Track, name: str | None = None) -> None:
    """Write a Track as an OpenSim storage file (.sto): the .mot's columns with stds, nis, markers_used."""
    write_table(path, storage_columns(model, track), name)
