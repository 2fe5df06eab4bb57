"""`artic-est export --osim`: the model as an OpenSim model, checked by OpenSim itself.

(a) OpenSim loads the file, and a .mot we write, set on its coordinates by column name, puts its
markers where `MarkerModel.positions` does; (b) OpenSim's InverseKinematicsTool on the exported
model recovers simulated angles exactly without noise, and with noise agrees with our filter within
what the two estimates' own uncertainties explain; (c) a calibrated YAML exports its calibrated values (the
command's refusals: tests/cli/test_export.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.cli import main
from artic_est.files.angles import write_calibrated_yaml
from artic_est.files.opensim import write_mot
from artic_est.files.osim_export import BODY_INERTIA_KG_M2, BODY_MASS_KG, write_osim
from artic_est.sources.files import write_markers
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import Track, track_recording

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, assert_close

pytestmark = pytest.mark.timeout(60)
MODELS = pytest.mark.parametrize("config", [INDEX_FINGER, CHAIN, CHAIN_FLOATING], ids=["index_finger", "chain", "chain_floating"])
IK_ACCURACY = 1e-8  # InverseKinematicsTool's `accuracy`; its default 1e-5 leaves degrees of error on a finger-sized model
ROTATIONAL = 1  # opensim.Coordinate.MotionType: Rotational


def poses_track(model: MarkerModel, q: np.ndarray) -> Track:
    """A Track holding the configurations q (K, nq) at 100 Hz (stds and the rest made up)."""
    rows = len(q)
    zeros = np.zeros((rows, model.nv))
    used = np.ones((rows, model.n_markers), bool)
    cov = np.tile(np.eye(model.nv) * 1e-6, (rows, 1, 1))
    return Track(np.arange(rows) / 100.0, q, zeros, zeros, zeros + 1e-3, np.zeros(rows), np.full(rows, 3), used, ~used, cov)


def random_poses(model: MarkerModel, n: int, seed: int) -> np.ndarray:
    """n configurations inside the limits; a floating base anywhere within 0.5 m, at any orientation."""
    rng = np.random.default_rng(seed)
    q = np.array([model.random_configuration(rng) for _ in range(n)])
    if model.floating:
        q[:, :3] = rng.uniform(-0.5, 0.5, (n, 3))
        q[:, 3:7] = Rotation.random(n, random_state=seed).as_quat()  # x, y, z, w: Pinocchio's order
    return q


def read_motion(osim, osim_model, path) -> dict[str, np.ndarray]:
    """An OpenSim motion file's columns by label, rotational coordinates in [rad] (the file in degrees)."""
    table = osim.TimeSeriesTable(str(path))
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    coordinates = osim_model.getCoordinateSet()
    columns = {}
    for label in table.getColumnLabels():
        values = table.getDependentColumn(label).to_numpy()
        rotational = coordinates.get(label).getMotionType() == ROTATIONAL
        columns[label] = np.radians(values) if rotational else values
    columns["time"] = np.asarray(table.getIndependentColumn())
    return columns


def marker_positions(osim_model, state, names) -> np.ndarray:
    """(M, 3) [m] marker positions in ground."""
    markers = osim_model.getMarkerSet()
    return np.array([[markers.get(n).getLocationInGround(state).get(i) for i in range(3)] for n in names])


# (a) the kinematics agree -------------------------------------------------------------------------


@MODELS
def test_a_mot_we_write_drives_the_exported_model_to_our_marker_positions(tmp_path, opensim, config):
    model = MarkerModel.from_yaml(config)
    names = write_osim(model, tmp_path / "model.osim")
    osim_model = opensim.Model(str(tmp_path / "model.osim"))
    state = osim_model.initSystem()
    coordinates = osim_model.getCoordinateSet()
    assert sorted(coordinates.get(i).getName() for i in range(coordinates.getSize())) == sorted(names.coordinates)
    assert osim_model.getMarkerSet().getSize() == model.n_markers

    q = random_poses(model, 6, seed=1)
    write_mot(tmp_path / "poses.mot", model, poses_track(model, q))
    motion = read_motion(opensim, osim_model, tmp_path / "poses.mot")
    assert set(motion) - {"time"} == set(names.coordinates)  # every column a coordinate, every coordinate a column
    for k in range(len(q)):
        for name in names.coordinates:
            coordinates.get(name).setValue(state, float(motion[name][k]), False)
        osim_model.realizePosition(state)
        assert_close(marker_positions(osim_model, state, model.marker_names), model.positions(q[k]), atol=1e-6)


@MODELS
def test_the_exported_joints_bodies_and_ranges(tmp_path, opensim, config):
    model = MarkerModel.from_yaml(config)
    write_osim(model, tmp_path / "model.osim")
    osim_model = opensim.Model(str(tmp_path / "model.osim"))
    state = osim_model.initSystem()  # the default pose: our zero pose, a floating base at its prior
    osim_model.realizePosition(state)
    assert_close(marker_positions(osim_model, state, model.marker_names), model.positions(model.neutral()), atol=1e-12)
    joints = {j.getName(): j for j in (osim_model.getJointSet().get(i) for i in range(osim_model.getJointSet().getSize()))}
    assert joints["base"].getConcreteClassName() == ("FreeJoint" if model.floating else "WeldJoint")
    assert joints["base"].getParentFrame().findBaseFrame().getName() == "ground"
    kinds = {"revolute": "PinJoint", "continuous": "PinJoint", "prismatic": "SliderJoint"}
    for name in model.joint_names:
        kind = model.config.urdf_info.joints[name].type
        assert joints[name].getConcreteClassName() == kinds[kind]
        coordinate = joints[name].get_coordinates(0)
        assert coordinate.getName() == name and not coordinate.getDefaultClamped()
        i = model.pin_model.joints[model.pin_model.getJointId(name)].idx_q
        expected = (-np.pi, np.pi) if kind == "continuous" else (model.lower[i], model.upper[i])
        assert_close([coordinate.getRangeMin(), coordinate.getRangeMax()], expected, atol=1e-12)
    bodies = osim_model.getBodySet()
    for i in range(bodies.getSize()):
        assert bodies.get(i).getMass() == BODY_MASS_KG
        assert bodies.get(i).getInertia().getMoments().get(0) == pytest.approx(BODY_INERTIA_KG_M2)
    assert bodies.getSize() == model.pin_model.njoints - (1 if model.floating else 0)  # a floating base's joint 0 is ground


def test_clamped_export_clamps_the_bounded_coordinates(tmp_path, opensim):
    model = MarkerModel.from_yaml(CHAIN)
    write_osim(model, tmp_path / "model.osim", clamped=True)
    osim_model = opensim.Model(str(tmp_path / "model.osim"))  # kept: its sets die with it
    coordinates = osim_model.getCoordinateSet()
    assert coordinates.get("j_rev").getDefaultClamped() and coordinates.get("j_pri").getDefaultClamped()
    assert not coordinates.get("j_cont").getDefaultClamped()  # continuous: never


# (b) OpenSim's inverse kinematics against the truth and against our filter ------------------------


def opensim_ik(osim, osim_path, trc_path, markers, times, out_dir) -> tuple[object, dict[str, np.ndarray]]:
    """Run OpenSim's InverseKinematicsTool (every marker weight 1) over a TRC; (the model, its motion's columns)."""
    osim_model = osim.Model(str(osim_path))
    osim_model.initSystem()
    tool = osim.InverseKinematicsTool()
    tool.setModel(osim_model)
    tool.set_marker_file(str(trc_path))
    tasks = tool.getIKTaskSet()
    for name in markers:
        task = osim.IKMarkerTask()
        task.setName(name)
        task.setApply(True)
        task.setWeight(1.0)
        tasks.cloneAndAppend(task)
    tool.setStartTime(float(times[0]))
    tool.setEndTime(float(times[-1]))
    tool.set_accuracy(IK_ACCURACY)
    tool.set_report_errors(False)
    tool.set_results_directory(str(out_dir))
    tool.setOutputMotionFileName(str(out_dir / "ik.mot"))
    assert tool.run()
    motion = read_motion(osim, osim_model, out_dir / "ik.mot")
    assert_close(motion["time"], times, atol=1e-9)
    return osim_model, motion


def wrapped(error: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * error))


def coordinate_errors(model: MarkerModel, motion: dict[str, np.ndarray], q: np.ndarray) -> dict[str, np.ndarray]:
    """Per coordinate, OpenSim's motion minus configurations q (K, nq): joints [rad] or [m] (angles wrapped),
    a floating base's `base_rot` (rotation angle [rad]) and `base_pos` (distance [m])."""
    values = np.array([model.joint_values(x) for x in q])
    errors = {}
    for k, name in enumerate(model.joint_names):
        error = motion[name] - values[:, k]
        errors[name] = error if model.config.urdf_info.joints[name].type == "prismatic" else wrapped(error)
    if model.floating:
        euler = np.c_[motion["base_rx"], motion["base_ry"], motion["base_rz"]]
        errors["base_rot"] = (Rotation.from_euler("XYZ", euler).inv() * Rotation.from_quat(q[:, 3:7])).magnitude()
        errors["base_pos"] = np.linalg.norm(np.c_[motion["base_tx"], motion["base_ty"], motion["base_tz"]] - q[:, :3], axis=1)
    return errors


def ik_stds(model: MarkerModel, q: np.ndarray, noise_m: float) -> dict[str, np.ndarray]:
    """The std of a per-frame least-squares fit of the markers at each q (K, nq) with i.i.d. noise (Cramér-Rao),
    per coordinate as `coordinate_errors` names them (the base: RMS rotation angle and distance)."""
    out: dict[str, list[float]] = {}
    for x in q:
        jac = model.dh_dq(model.p, x).reshape(-1, model.nv)
        cov = noise_m**2 * np.linalg.inv(jac.T @ jac)
        for name in model.joint_names:
            i = model.joint_tangent_index(name)
            out.setdefault(name, []).append(np.sqrt(cov[i, i]))
        if model.floating:
            out.setdefault("base_pos", []).append(np.sqrt(np.trace(cov[:3, :3])))
            out.setdefault("base_rot", []).append(np.sqrt(np.trace(cov[3:6, 3:6])))
    return {k: np.array(v) for k, v in out.items()}


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def unit(model: MarkerModel, name: str) -> tuple[float, str]:
    linear = name == "base_pos" or (name in model.joint_names and model.config.urdf_info.joints[name].type == "prismatic")
    return (1000.0, "mm") if linear else (np.degrees(1.0), "deg")


@MODELS
def test_opensim_ik_on_the_export_recovers_noiseless_simulated_angles(tmp_path, opensim, config):
    model = MarkerModel.from_yaml(config)
    write_osim(model, tmp_path / "model.osim")
    data, truth = simulate(model, seconds=1.0, rate=100.0, noise=0.0, seed=3)
    write_markers(tmp_path / "trial.trc", data)
    _, motion = opensim_ik(opensim, tmp_path / "model.osim", tmp_path / "trial.trc", model.marker_names, data.times, tmp_path)
    for name, error in coordinate_errors(model, motion, truth.q).items():
        scale, what = unit(model, name)
        assert rms(error) * scale < 0.01, f"{name}: OpenSim IK off the truth by {rms(error) * scale:.4f} {what} RMS"


@MODELS
def test_opensim_ik_and_our_filter_agree_within_what_the_noise_explains(tmp_path, opensim, config):
    """With 1 mm noise: OpenSim's per-frame IK is as good as a least-squares fit can be (its error within
    1.5x the Cramér-Rao std), and our filter's angles differ from it by no more than both estimates'
    stds together explain (1.5x their root sum of squares); the first 0.1 s of filter convergence skipped."""
    noise = 0.001
    model = MarkerModel.from_yaml(config)
    model = model.with_params(model.p, marker_std=(noise,) * model.n_markers)  # the filter told the true noise
    write_osim(model, tmp_path / "model.osim")
    data, truth = simulate(model, seconds=1.0, rate=100.0, noise=noise, seed=5)
    write_markers(tmp_path / "trial.trc", data)
    _, motion = opensim_ik(opensim, tmp_path / "model.osim", tmp_path / "trial.trc", model.marker_names, data.times, tmp_path)
    track = track_recording(model, data)[0]
    settled = data.times >= 0.1
    ik_error = coordinate_errors(model, motion, truth.q)
    ours_error = coordinate_errors(model, motion, track.q)  # OpenSim minus ours
    ik_std = ik_stds(model, truth.q, noise)
    filter_std = {name: track.q_std[:, model.joint_tangent_index(name)] for name in model.joint_names}
    if model.floating:
        filter_std["base_pos"] = np.linalg.norm(track.q_std[:, :3], axis=1)
        filter_std["base_rot"] = np.linalg.norm(track.q_std[:, 3:6], axis=1)
    for name in ik_error:
        scale, what = unit(model, name)
        ik, ik_expected = rms(ik_error[name][settled]), rms(ik_std[name][settled])
        assert ik <= 1.5 * ik_expected, f"{name}: OpenSim IK {ik * scale:.3f} {what} RMS off the truth, {ik_expected * scale:.3f} expected"
        apart, explained = rms(ours_error[name][settled]), np.hypot(ik_expected, rms(filter_std[name][settled]))
        assert apart <= 1.5 * explained, f"{name}: OpenSim's and ours {apart * scale:.3f} {what} apart, {explained * scale:.3f} explained"


# (c) a calibrated YAML --------------------------------------------------------------------------


def test_export_of_a_calibrated_yaml_carries_the_calibrated_lengths_offsets_and_base(tmp_path, capsys, opensim):
    model = MarkerModel.from_plugin("index_finger")
    true_p = model.p.copy()
    true_p[model.params.index("pip_flex.length")] += 0.004  # a subject 4 mm longer in the proximal phalanx
    true_p[model.params.index("m7.z")] += 0.003
    data, _ = simulate(model, seconds=2.0, rate=100.0, noise=0.0005, seed=2, params=true_p)
    result = calibrate(model, data.markers, frames=20)
    write_calibrated_yaml(tmp_path / "calib.yaml", result, model.config)
    calibrated = MarkerModel.from_yaml(tmp_path / "calib.yaml")
    length = calibrated.p[calibrated.params.index("pip_flex.length")]
    assert abs(length - 0.045) > 0.002  # calibrated away from the plugin's default

    out = tmp_path / "subject.osim"
    assert main(["export", "--config", str(tmp_path / "calib.yaml"), "--osim", str(out)]) == 0
    assert f"wrote {out} (5 bodies, 5 joints, 4 coordinates, 7 markers)" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.yaml", "subject.osim"]  # no temporary file left
    osim_model = opensim.Model(str(out))
    state = osim_model.initSystem()
    pip = osim_model.getJointSet().get("pip_flex").getParentFrame().findTransformInBaseFrame().p()
    assert_close([pip.get(i) for i in range(3)], [length, 0.0, 0.0], atol=1e-12)  # axis [1, 0, 0] in the proximal link
    m7 = osim_model.getMarkerSet().get("m7")
    assert m7.getParentFrame().getName() == "distal"
    assert_close([m7.get_location().get(i) for i in range(3)], calibrated.p[calibrated.params.offsets][-3:], atol=1e-12)
    base = osim_model.getJointSet().get("base").getParentFrame().findTransformInBaseFrame()
    pose = calibrated.base_pose()
    assert_close([base.p().get(i) for i in range(3)], pose.translation, atol=1e-12)
    assert_close([[base.R().get(i, j) for j in range(3)] for i in range(3)], pose.rotation, atol=1e-12)
    q = calibrated.random_configuration(np.random.default_rng(0))
    for name, value in zip(calibrated.joint_names, calibrated.joint_values(q)):
        osim_model.getCoordinateSet().get(name).setValue(state, float(value), False)
    osim_model.realizePosition(state)
    assert_close(marker_positions(osim_model, state, calibrated.marker_names), calibrated.positions(q), atol=1e-9)
    assert not np.allclose(calibrated.positions(q), model.positions(q), atol=1e-3)  # the default model's differ
