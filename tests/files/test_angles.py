"""Results out (files/angles.py): the angles CSV / NPZ and the calibrated YAML read back (calibrated again), written
atomically, and bad paths refused before writing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.config import CouplingConfig
from artic_est.errors import ArticError, ConfigError, TrackingError
from artic_est.files.angles import angle_columns, calibrated_config_dict, write_angles, write_calibrated_yaml
from artic_est.plots import read_angles
from artic_est.tracking.recording import Track

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, assert_close

CSV_RTOL = 1e-8  # the CSV keeps 9 significant digits


def made_up_track(model: MarkerModel, rows: int = 12, seed: int = 0) -> Track:
    """A Track of random poses, stds, NIS and marker masks: every column differs from the others."""
    rng = np.random.default_rng(seed)
    q = np.array([model.random_configuration(rng) for _ in range(rows)])
    if model.floating:
        q[:, :3] = rng.normal(0.0, 0.3, (rows, 3))
        q[:, 3:7] = rng.normal(size=(rows, 4))
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    q_std = rng.uniform(0.001, 0.1, (rows, model.nv))
    used = rng.random((rows, model.n_markers)) < 0.7
    gated = ~used & (rng.random((rows, model.n_markers)) < 0.5)
    return Track(np.arange(rows) / 480.0, q, rng.normal(size=(rows, model.nv)), rng.normal(size=(rows, model.nv)), q_std,
                 rng.uniform(0.0, 20.0, rows), 3 * used.sum(axis=1), used, gated, np.array([np.diag(s**2) for s in q_std]))  # fmt: skip


@pytest.fixture(scope="module")
def chain() -> MarkerModel:
    """Revolute, prismatic and continuous joints on a fixed base."""
    return MarkerModel.from_yaml(CHAIN)


# angles CSV / NPZ ---------------------------------------------------------------------------------


@pytest.mark.parametrize("degrees", [False, True], ids=["rad", "deg"])
def test_angle_columns_put_angles_in_the_unit_asked_and_lengths_in_metres(chain, degrees):
    track = made_up_track(chain)
    columns = angle_columns(chain, track, degrees)
    names = ["j_rev", "j_pri", "j_cont"]
    assert list(columns) == ["time"] + [c for n in names for c in (n, f"{n}_std")] + ["nis", "markers_used"]
    values = np.array([chain.joint_values(q) for q in track.q])
    scale = np.degrees(1.0) if degrees else 1.0
    for n, (name, factor) in enumerate(zip(names, (scale, 1.0, scale))):  # j_pri is prismatic: [m] either way
        assert_close(columns[name], values[:, n] * factor, atol=1e-12)
        assert_close(columns[f"{name}_std"], track.q_std[:, chain.joint_tangent_index(name)] * factor, atol=1e-12)
    j = chain.pin_model.joints[chain.pin_model.getJointId("j_cont")].idx_q
    assert_close(columns["j_cont"] / scale, np.arctan2(track.q[:, j + 1], track.q[:, j]), atol=1e-12)  # (cos, sin) -> angle
    assert_close(columns["time"], track.time, atol=0.0)
    assert_close(columns["nis"], track.nis, atol=0.0)
    assert np.array_equal(columns["markers_used"], track.used.sum(axis=1))


def test_a_floating_base_has_its_pose_in_metres_and_quaternion_and_its_rotation_std_in_the_unit_asked():
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    track = made_up_track(model, seed=1)
    columns = angle_columns(model, track, degrees=True)
    base = ["base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw"]
    assert list(columns)[7:14] == base and list(columns)[-2:] == ["nis", "markers_used"]
    assert_close(np.column_stack([columns[c] for c in base]), track.q[:, :7], atol=0.0)
    assert_close(np.column_stack([columns[f"base_{c}_std"] for c in "xyz"]), track.q_std[:, :3], atol=0.0)
    assert_close(np.column_stack([columns[f"base_r{c}_std"] for c in "xyz"]), np.degrees(track.q_std[:, 3:6]), atol=1e-12)


@pytest.mark.parametrize("degrees", [False, True], ids=["rad", "deg"])
@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_angles_files_read_back_as_written(chain, tmp_path, ext, degrees):
    """write_angles, then plots.read_angles: the joints, values, stds, markers used and units come back."""
    track = made_up_track(chain, seed=2)
    path = tmp_path / f"angles{ext}"
    path.write_text("an older file")
    write_angles(path, chain, track, degrees=degrees)
    table = read_angles(path)
    columns = angle_columns(chain, track, degrees)
    assert table.joints == chain.joint_names and table.degrees == degrees
    rtol = CSV_RTOL if ext == ".csv" else 0.0
    assert_close(table.time, track.time, atol=1e-15, rtol=rtol)
    assert_close(table.values, np.column_stack([columns[n] for n in chain.joint_names]), atol=1e-15, rtol=rtol)
    assert_close(table.std, np.column_stack([columns[f"{n}_std"] for n in chain.joint_names]), atol=1e-15, rtol=rtol)
    assert np.array_equal(table.markers_used, track.used.sum(axis=1))
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # replaced in place, no temporary left


def test_csv_has_a_units_line_in_degrees_only_and_whole_marker_counts(chain, tmp_path):
    track = made_up_track(chain, seed=3)
    write_angles(tmp_path / "deg.csv", chain, track, degrees=True)
    write_angles(tmp_path / "rad.csv", chain, track)
    deg, rad = (tmp_path / "deg.csv").read_text().splitlines(), (tmp_path / "rad.csv").read_text().splitlines()
    assert deg[0] == "# units: deg" and deg[1] == rad[0] and rad[0].startswith("time,")
    assert [row.split(",")[-1] for row in rad[1:]] == [str(n) for n in track.used.sum(axis=1)]
    assert len(rad) == len(track) + 1


def test_npz_holds_the_whole_state_and_the_names(chain, tmp_path):
    track = made_up_track(chain, seed=4)
    write_angles(tmp_path / "angles.npz", chain, track, degrees=True)
    with np.load(tmp_path / "angles.npz", allow_pickle=False) as npz:
        for name in ("q", "qd", "qdd", "q_std", "q_cov", "dof", "used", "gated"):
            assert np.array_equal(npz[name], getattr(track, name)), name
        assert npz["joints"].tolist() == list(chain.joint_names) and npz["markers"].tolist() == list(chain.marker_names)
        assert npz["tangent_names"].tolist() == list(chain.tangent_names) and str(npz["units"]) == "deg"
        assert_close(npz["j_rev"], angle_columns(chain, track, degrees=True)["j_rev"], atol=0.0)


def test_bad_angles_paths_are_refused_before_anything_is_written(chain, tmp_path):
    track = made_up_track(chain)
    with pytest.raises(TrackingError, match=r"unknown angles format '\.txt'; write \.csv, \.npz, \.c3d, \.mot or \.sto"):
        write_angles(tmp_path / "angles.txt", chain, track)
    with pytest.raises(ArticError, match="folder .* does not exist; create it first"):
        write_angles(tmp_path / "missing" / "angles.csv", chain, track)
    (tmp_path / "out.csv").mkdir()
    with pytest.raises(ArticError, match="is a folder; give a file name"):
        write_angles(tmp_path / "out.csv", chain, track)
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"] and not list((tmp_path / "out.csv").iterdir())


# calibrated YAML ----------------------------------------------------------------------------------

COUPLING = CouplingConfig("j_cont", "j_rev", -0.5, 0.2)


@pytest.fixture(scope="module")
def coupled_result():
    """The chain with a coupling and marker r1's offset held (std 0), calibrated from 20 noisy frames: (input config, result)."""
    config = MarkerModel.from_yaml(CHAIN).config
    held = dataclasses.replace(config.markers[0], std=0.0)
    config = dataclasses.replace(config, couplings=(COUPLING,), markers=(held,) + config.markers[1:])
    model = MarkerModel(config)
    rng = np.random.default_rng(5)
    clean = np.array([model.positions(model.random_configuration(rng, 0.05)) for _ in range(20)])
    return config, calibrate(model, clean + rng.normal(0.0, 0.002, clean.shape), frames=np.arange(20))


def test_calibrated_yaml_loads_back_with_its_couplings_noise_and_values(coupled_result, tmp_path):
    config, result = coupled_result
    path = tmp_path / "calib.yaml"
    write_calibrated_yaml(path, result, config)
    loaded = MarkerModel.from_yaml(path)
    assert loaded.config.couplings == (COUPLING,) and loaded.config.joints == config.joints
    assert loaded.config.urdf == config.urdf and not yaml.safe_load(path.read_text())["urdf"].startswith("/")
    rest = slice(loaded.params.segments.start, None)  # segments and offsets: the values, rounded to 1e-6 m
    assert_close(loaded.p[rest], result.params[rest], atol=6e-7)
    assert np.all(loaded.params.std[[loaded.params.index(f"r1.{c}") for c in "xyz"]] == 0.0)  # a held offset stays held
    assert_close(loaded.marker_std, result.marker_std_m, rtol=5e-3)  # one noise per marker, 3 digits
    assert loaded.config.calibration["frames"] == list(range(20))
    assert path.read_text().startswith("# calibrated by artic-est from 20 frames; load with --config\n")


def test_one_noise_for_every_marker_is_written_as_one_number(coupled_result, tmp_path):
    config, result = coupled_result
    same = MarkerModel(dataclasses.replace(result.model.config, marker_std=(0.0025,) * result.model.n_markers), result.model.p)
    data = calibrated_config_dict(dataclasses.replace(result, model=same), tmp_path / "calib.yaml", config)
    assert data["noise"]["marker_std"] == 0.0025
    assert isinstance(calibrated_config_dict(result, tmp_path / "calib.yaml", config)["noise"]["marker_std"], dict)


def test_covariance_is_written_for_the_free_parameters_only(coupled_result, tmp_path):
    config, result = coupled_result
    block = calibrated_config_dict(result, tmp_path / "calib.yaml", config)["calibration"]
    names, matrix = result.model.config.covariance
    free = [n for n, v in zip(names, np.diag(matrix)) if v > 0]
    assert block["parameter_names"] == free and set(names) - set(free) == {"r1.x", "r1.y", "r1.z"}  # the held offset left out
    assert np.array(block["covariance"]).shape == (len(free), len(free))


def test_a_calibrated_yaml_that_would_not_load_back_is_not_written(coupled_result, tmp_path):
    """The index finger's config with the chain's result: joints that the chain's URDF lacks."""
    _, result = coupled_result
    path = tmp_path / "calib.yaml"
    path.write_text("old")
    with pytest.raises(ConfigError, match="mcp_abd"):
        write_calibrated_yaml(path, result, MarkerModel.from_plugin("index_finger").config)
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["calib.yaml"]
    (tmp_path / "folder.yaml").mkdir()
    with pytest.raises(ArticError, match="is a folder"):
        write_calibrated_yaml(tmp_path / "folder.yaml", result)


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_yaml_round_trip(finger, calibrated, tmp_path):
    _, result = calibrated
    path = tmp_path / "sub" / "calib.yaml"
    path.parent.mkdir()
    write_calibrated_yaml(path, result, finger.config)
    loaded = MarkerModel.from_yaml(path)
    prm = loaded.params
    assert prm.names == finger.params.names
    assert_close(loaded.base_pose().homogeneous, finger.with_params(result.params).base_pose().homogeneous, atol=1e-6)
    rest = slice(prm.segments.start, None)
    assert_close(loaded.p[rest], result.params[rest], atol=1e-6)
    assert_close(loaded.params.std[prm.segments], result.std[prm.segments], atol=0, rtol=5e-3)
    offsets = result.std[prm.offsets].reshape(-1, 3).max(axis=1)
    assert_close(loaded.params.std[prm.offsets].reshape(-1, 3)[:, 0], offsets, rtol=5e-3)
    assert_close(loaded.params.std[3:6], result.model.params.std[3:6], rtol=5e-3)
    assert loaded.config.joints == finger.config.joints and loaded.config.jerk_psd == finger.config.jerk_psd
    assert_close(loaded.marker_std, result.marker_std_m, rtol=5e-3)  # the noise the residuals measured
    assert_close(loaded.param_covariance, result.model.param_covariance, atol=1e-12, rtol=1e-6)
    block = loaded.config.calibration
    assert_close(list(block["marker_std_prior_m"].values()), finger.marker_std)
    assert block["frames"] == result.frames.tolist()
    assert set(block["rms_m"]) == set(finger.marker_names)
    assert block["unidentified"] == result.unidentified and block["warnings"] == result.warnings
    assert {"cost", "solver_s"} <= set(block)
    text = yaml.safe_load(path.read_text())
    assert not text["urdf"].startswith("/") and (path.parent / text["urdf"]).resolve() == finger.config.urdf  # relative to the file
    # the calibrated file calibrates again: its posterior is the new prior
    again = calibrate(loaded, calibrated[0], frames=result.frames)
    assert np.all(again.std[loaded.params.std > 0] <= loaded.params.std[loaded.params.std > 0] * (1 + 1e-9))


def test_yaml_write_is_atomic(calibrated, tmp_path):
    _, result = calibrated
    with pytest.raises(Exception, match="does not exist"):
        write_calibrated_yaml(tmp_path / "missing" / "calib.yaml", result)
    target = tmp_path / "calib.yaml"
    target.write_text("old")
    write_calibrated_yaml(target, result)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.yaml"]  # no temporary left behind
    assert "calibration:" in target.read_text()
