"""`track --out angles.mot / angles.sto`: OpenSim's motion and storage files.

A strict reader written from the format's description checks what is written: the name line, the
key=value header (version=1, nRows, nColumns, inDegrees=yes) up to `endheader`, one tab-separated
label row starting with `time`, then exactly nRows rows of nColumns numbers; and OpenSim itself
(the `opensim` package) reads the files back where it installs.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.files.angles import write_angles
from artic_est.files.opensim import base_euler_xyz, euler_xyz_from_body_rate, write_mot, write_sto
from artic_est.sources import simulate, write_markers
from artic_est.tracking.recording import Track, track_recording

from conftest import CHAIN_FLOATING, assert_close

HEADER_KEYS = ("version", "nRows", "nColumns", "inDegrees")


def read_opensim(path):
    """(name, header, labels, data (nRows, nColumns)) of an OpenSim text file; AssertionError on any deviation."""
    with open(path, encoding="utf-8", newline="") as handle:
        text = handle.read()
    assert text.endswith("\n") and "\r" not in text and "\n\n" not in text, "LF line ends, no blank line"
    lines = text[:-1].split("\n")
    name, end = lines[0], lines.index("endheader")
    assert name.strip() == name and name and "=" not in name, f"first line is the name: {name!r}"
    header = dict(line.split("=", 1) for line in lines[1:end])
    assert len(header) == end - 1 and tuple(header) == HEADER_KEYS, lines[1:end]
    assert header["version"] == "1" and header["inDegrees"] == "yes"
    n_rows, n_columns = int(header["nRows"]), int(header["nColumns"])
    labels = lines[end + 1].split("\t")
    assert labels[0] == "time" and len(labels) == n_columns and len(set(labels)) == n_columns, labels
    assert all(label and label.strip() == label and " " not in label for label in labels), labels
    rows = [line.split("\t") for line in lines[end + 2:]]
    assert len(rows) == n_rows, f"nRows={n_rows}, {len(rows)} rows"
    assert all(len(row) == n_columns and all(cell.strip() == cell for cell in row) for row in rows)
    data = np.array([[float(cell) for cell in row] for row in rows]).reshape(n_rows, n_columns)
    assert np.isfinite(data).all() and np.all(np.diff(data[:, 0]) > 0), "finite numbers, time increasing"
    return name, header, labels, data


def column(labels, data, name):
    return data[:, labels.index(name)]


@pytest.fixture(scope="module")
def finger():
    """The index finger plugin tracked over 1 s of simulated markers: (model, Track)."""
    model = MarkerModel.from_plugin("index_finger")
    data, _ = simulate(model, seconds=1.0, rate=240.0, occlusion=0.1, seed=4)
    return model, track_recording(model, data)[0]


@pytest.fixture(scope="module")
def floating():
    """The floating chain (revolute, prismatic, continuous joints) tracked over 1 s: (model, Track)."""
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    data, _ = simulate(model, seconds=1.0, rate=200.0, seed=1)
    return model, track_recording(model, data)[0]


def spinning_track(model: MarkerModel, rows: int = 60, seed: int = 0) -> Track:
    """A made-up Track of a floating model whose base turns twice about a tilted axis, random covariances."""
    rng = np.random.default_rng(seed)
    turn = Rotation.from_rotvec(np.outer(np.linspace(0.0, 4 * np.pi, rows), [0.8, 0.5, 0.33]))
    q = np.array([pin.randomConfiguration(model.pin_model) for _ in range(rows)])
    q[:, :3], q[:, 3:7] = rng.normal(size=(rows, 3)), turn.as_quat()  # x, y, z, w: Pinocchio's order
    a = rng.normal(size=(rows, model.nv, model.nv)) * 0.05
    cov = a @ a.transpose(0, 2, 1) + 1e-4 * np.eye(model.nv)
    zeros = np.zeros((rows, model.nv))
    used = np.ones((rows, model.n_markers), bool)
    return Track(np.arange(rows) / 100.0, q, zeros, zeros, np.sqrt(np.einsum("kii->ki", cov)), rng.random(rows),
                 np.full(rows, 3), used, ~used, cov)


def test_mot_of_the_index_finger_has_the_joint_angles_in_degrees(tmp_path, finger):
    model, track = finger
    path = tmp_path / "trial_03.mot"
    write_angles(path, model, track)
    name, header, labels, data = read_opensim(path)
    assert name == "trial_03" and header["nRows"] == str(len(track)) and header["nColumns"] == "5"
    assert labels == ["time", "mcp_abd", "mcp_flex", "pip_flex", "dip_flex"]
    assert_close(data[:, 0], track.time, atol=1e-9)
    values = np.array([model.joint_values(q) for q in track.q])
    assert_close(data[:, 1:], np.degrees(values), atol=1e-6)


def test_sto_of_the_index_finger_has_stds_nis_and_markers_used(tmp_path, finger):
    model, track = finger
    path = tmp_path / "angles.sto"
    write_sto(path, model, track, name="subject 1 trial")
    name, header, labels, data = read_opensim(path)
    assert name == "subject 1 trial" and header["inDegrees"] == "yes"
    assert labels == ["time", "mcp_abd", "mcp_abd_std", "mcp_flex", "mcp_flex_std", "pip_flex", "pip_flex_std",
                      "dip_flex", "dip_flex_std", "nis", "markers_used"]
    for joint in model.joint_names:
        assert_close(column(labels, data, f"{joint}_std"), np.degrees(track.q_std[:, model.joint_tangent_index(joint)]), atol=1e-6)
    assert_close(column(labels, data, "nis"), track.nis, atol=1e-6)
    assert np.array_equal(column(labels, data, "markers_used"), track.used.sum(axis=1))
    assert "\t" + str(int(track.used.sum(axis=1)[0])) + "\n" in path.read_text()  # a count, written as an integer


def test_mot_of_a_floating_base_pose_and_units(tmp_path, floating):
    model, track = floating
    path = tmp_path / "floating.mot"
    write_angles(path, model, track, degrees=False)  # --degrees or not: OpenSim's files are in degrees
    _, header, labels, data = read_opensim(path)
    assert labels == ["time", "base_tx", "base_ty", "base_tz", "base_rx", "base_ry", "base_rz", "j_rev", "j_pri", "j_cont"]
    assert header["nColumns"] == "10" and header["nRows"] == str(len(track))
    assert_close(data[:, 1:4], track.q[:, :3], atol=1e-9)  # m, world frame
    rotation = Rotation.from_euler("XYZ", data[:, 4:7], degrees=True).as_matrix()  # body-fixed X-Y-Z
    assert_close(rotation, Rotation.from_quat(track.q[:, 3:7]).as_matrix(), atol=1e-7)
    assert_close(rotation, np.array([pin.Quaternion(q[6], *q[3:6]).toRotationMatrix() for q in track.q]), atol=1e-7)
    values = np.array([model.joint_values(q) for q in track.q])
    assert_close(column(labels, data, "j_rev"), np.degrees(values[:, 0]), atol=1e-6)
    assert_close(column(labels, data, "j_pri"), values[:, 1], atol=1e-9)  # prismatic: metres
    assert_close(column(labels, data, "j_cont"), np.degrees(values[:, 2]), atol=1e-6)


def test_the_base_orientation_is_unwrapped_without_360_degree_jumps(tmp_path):
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    track = spinning_track(model)
    write_mot(tmp_path / "spin.mot", model, track)
    _, _, labels, data = read_opensim(tmp_path / "spin.mot")
    euler = data[:, 4:7]
    assert np.abs(np.diff(euler, axis=0)).max() < 90.0 and np.ptp(euler, axis=0).max() > 360.0
    assert np.abs(column(labels, data, "base_ry")).max() <= 90.0
    assert_close(Rotation.from_euler("XYZ", euler, degrees=True).as_matrix(), Rotation.from_quat(track.q[:, 3:7]).as_matrix(), atol=1e-7)


def test_euler_rate_matrix_matches_finite_differences_of_local_rotations():
    rng = np.random.default_rng(2)
    angles = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], size=(20, 3))
    gain = euler_xyz_from_body_rate(angles)
    h = 1e-6
    for k, a in enumerate(angles):
        r = Rotation.from_euler("XYZ", a)
        numeric = np.column_stack([(Rotation.from_euler("XYZ", a) * Rotation.from_rotvec(h * e)).as_euler("XYZ") - a
                                   for e in np.eye(3)]) / h
        assert_close(gain[k], (np.angle(np.exp(1j * numeric * h)) / h), atol=1e-4)
        assert_close(Rotation.from_euler("XYZ", base_euler_xyz(r.as_quat()[None])[0]).as_matrix(), r.as_matrix(), atol=1e-12)


def test_sto_base_stds_are_the_tangent_covariance_propagated_to_the_written_coordinates(tmp_path):
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    track = spinning_track(model, rows=12, seed=5)
    write_sto(tmp_path / "spin.sto", model, track)
    _, _, labels, data = read_opensim(tmp_path / "spin.sto")
    assert labels[1:13] == [f"base_{c}{s}" for c in ("tx", "ty", "tz", "rx", "ry", "rz") for s in ("", "_std")]
    assert labels[13:] == ["j_rev", "j_rev_std", "j_pri", "j_pri_std", "j_cont", "j_cont_std", "nis", "markers_used"]
    h = 1e-6
    for k, q in enumerate(track.q):  # Jacobian of (world position [m], Euler angles [deg]) w.r.t. the tangent, numerically
        def written(dv, q=q):
            moved = pin.integrate(model.pin_model, q, dv)
            return np.r_[moved[:3], np.degrees(Rotation.from_quat(moved[3:7]).as_euler("XYZ"))]

        jac = np.column_stack([(written(h * e) - written(-h * e)) / (2 * h) for e in np.eye(model.nv)])
        expected = np.sqrt(np.diag(jac @ track.q_cov[k] @ jac.T))
        assert_close(data[k, 2:13:2], expected, rtol=1e-4, atol=1e-9)
    for joint, scale in (("j_rev", np.degrees(1.0)), ("j_pri", 1.0), ("j_cont", np.degrees(1.0))):
        assert_close(column(labels, data, f"{joint}_std"), track.q_std[:, model.joint_tangent_index(joint)] * scale, atol=1e-7)


@pytest.mark.parametrize("ext", [".mot", ".sto"])
def test_cli_track_writes_opensim_files(tmp_path, capsys, ext):
    model = MarkerModel.from_plugin("index_finger")
    data, _ = simulate(model, seconds=1.5, rate=200.0, occlusion=0.1, seed=6)
    markers = tmp_path / "walk_01.trc"
    write_markers(markers, data)
    out = tmp_path / f"x{ext}"
    assert main(["track", "--plugin", "index_finger", "--markers", str(markers), "--out", str(out), "--no-tune"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    name, header, labels, rows = read_opensim(out)
    assert name == "x" and int(header["nRows"]) == len(data) and labels[:2] == ["time", "mcp_abd"]
    assert (labels[-2:] == ["nis", "markers_used"]) == (ext == ".sto")
    flexion = column(labels, rows, "mcp_flex")
    assert np.ptp(flexion) > 10.0  # degrees: radians would span a few units at most


def test_cli_refuses_an_unknown_angles_extension_in_one_line(tmp_path, capsys):
    model = MarkerModel.from_plugin("index_finger")
    data, _ = simulate(model, seconds=0.5, rate=100.0, seed=7)
    markers = tmp_path / "m.npz"
    write_markers(markers, data)
    out = tmp_path / "angles.txt"
    assert main(["track", "--plugin", "index_finger", "--markers", str(markers), "--out", str(out), "--no-tune"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and ".mot or .sto" in err[0], err
    assert not out.exists() and not list(tmp_path.glob(".angles*"))


# OpenSim itself ------------------------------------------------------------------------------------


def _table_columns(osim, path):
    table = osim.TimeSeriesTable(str(path))
    labels = list(table.getColumnLabels())
    values = np.column_stack([table.getDependentColumn(label).to_numpy() for label in labels])
    return table, labels, np.asarray(table.getIndependentColumn()), values


@pytest.mark.parametrize("ext", [".mot", ".sto"])
def test_opensim_reads_the_files_back(tmp_path, opensim, floating, ext):
    model, track = floating
    path = tmp_path / f"trial{ext}"
    write_angles(path, model, track)
    _, _, labels, data = read_opensim(path)

    table, table_labels, time, values = _table_columns(opensim, path)
    assert table_labels == labels[1:] and table.getNumRows() == len(track)
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    assert table.getTableMetaDataAsString("header") == "trial"
    assert_close(time, track.time, atol=1e-9)
    assert_close(values, data[:, 1:], atol=0.0)
    euler = values[:, [table_labels.index(n) for n in ("base_rx", "base_ry", "base_rz")]]
    assert_close(Rotation.from_euler("XYZ", euler, degrees=True).as_matrix(), Rotation.from_quat(track.q[:, 3:7]).as_matrix(), atol=1e-7)
    assert_close(values[:, table_labels.index("j_pri")], [model.joint_values(q)[1] for q in track.q], atol=1e-9)  # m

    storage = opensim.Storage(str(path))
    storage_labels = storage.getColumnLabels()
    assert [storage_labels.get(i) for i in range(storage_labels.getSize())] == labels
    assert storage.isInDegrees() and storage.getSize() == len(track) and storage.getName() == "trial"
    for label in ("j_rev", "j_pri", labels[-1]):
        column_values = opensim.ArrayDouble()
        storage.getDataColumn(label, column_values)
        assert_close([column_values.get(i) for i in range(column_values.getSize())], column(labels, data, label), atol=0.0)


def test_opensim_free_joint_poses_the_body_as_the_quaternion(opensim, floating):
    """base_rx, base_ry, base_rz set on an OpenSim FreeJoint give the body the tracked orientation and position."""
    model, track = floating
    osim_model = opensim.Model()
    body = opensim.Body("base", 1.0, opensim.Vec3(0), opensim.Inertia(1))
    joint = opensim.FreeJoint("free", osim_model.getGround(), body)
    osim_model.addBody(body)
    osim_model.addJoint(joint)
    state = osim_model.initSystem()
    pose = np.c_[base_euler_xyz(track.q[:, 3:7]), track.q[:, :3]]  # FreeJoint's order: rx, ry, rz [rad], tx, ty, tz [m]
    for k in (0, len(track) // 2, len(track) - 1):
        for i, value in enumerate(pose[k]):
            joint.get_coordinates(i).setValue(state, float(value), False)
        osim_model.realizePosition(state)
        transform = body.getTransformInGround(state)
        rotation = np.array([[transform.R().get(i, j) for j in range(3)] for i in range(3)])
        assert_close(rotation, Rotation.from_quat(track.q[k, 3:7]).as_matrix(), atol=1e-9)
        assert_close([transform.p().get(i) for i in range(3)], track.q[k, :3], atol=1e-12)
