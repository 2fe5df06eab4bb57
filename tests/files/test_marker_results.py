"""`track --out result.c3d` and `track --filled FILE`: the model's markers from a track (marker_results).

The C3D is read back by ezc3d itself (labels, POINT:ANGLES / SCALARS, units, values, frame count,
beyond 65,535 frames too); the gap-filled markers keep every measured sample to the bit, put the
model's prediction in the gaps with a std that is J P Jᵀ (checked against finite differences) and
that covers the simulated truth at 2σ.
"""

from __future__ import annotations

import csv
import dataclasses
import os

import ezc3d
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

import artic_est.sources.files as marker_files
from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import ArticError, TrackingError
from artic_est.files.angles import write_angles
from artic_est.files.marker_results import (
    check_filled_path,
    check_frame_grid,
    fill_markers,
    filled_flags_path,
    frame_rows,
    model_markers,
    predict_markers,
    write_filled,
    write_results_c3d,
)
from artic_est.sources import MarkerData, read_markers, simulate, write_markers
from artic_est.tracking.recording import Track, track_recording

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, assert_close

pytestmark = pytest.mark.timeout(60)

FLOAT32_MM = 1e-4  # [mm]: what a float C3D keeps of positions up to ~1 m (float32, 7 digits)
FLOAT32_DEG = 1e-4  # [deg]: of angles up to a few hundred degrees


@pytest.fixture(scope="module")
def finger():
    """The index finger, 2 s at 240 Hz with 30 % occlusion, filtered: (model, data, truth, track)."""
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, truth = simulate(model, seconds=2.0, rate=240.0, occlusion=0.3, seed=3)
    return model, data, truth, track_recording(model, data)[0]


@pytest.fixture(scope="module")
def floating():
    """The floating chain (revolute, prismatic, continuous joints), 1 s at 200 Hz, 20 % occlusion: (model, data, track)."""
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    data, _ = simulate(model, seconds=1.0, rate=200.0, occlusion=0.2, seed=1)
    return model, data, track_recording(model, data)[0]


def read_c3d_back(path):
    """(labels, POINT parameters, points (T, P, 3), residuals (T, P)) as ezc3d reads the file."""
    c3d = ezc3d.c3d(str(path))
    point = c3d["parameters"]["POINT"]
    return (list(point["LABELS"]["value"]), point, c3d["data"]["points"][:3].transpose(2, 1, 0),
            c3d["data"]["meta_points"]["residuals"][0].T)


def read_angles_csv(path):
    with open(path, newline="") as handle:
        rows = [row for row in csv.reader(handle) if not row[0].startswith("#")]
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def float32_mm(markers_m):
    return np.float32(markers_m / 1e-3).astype(float)


# the C3D of results ------------------------------------------------------------------------------


def test_c3d_holds_the_markers_the_model_markers_and_the_angles(tmp_path, finger):
    model, data, _, track = finger
    write_angles(tmp_path / "result.c3d", model, track, data=data)
    write_angles(tmp_path / "angles.csv", model, track, degrees=True)
    labels, point, points, residuals = read_c3d_back(tmp_path / "result.c3d")
    names = list(model.marker_names)
    assert labels == names + [f"{n}_model" for n in names] + list(model.joint_names)
    assert list(point["ANGLES"]["value"]) == list(model.joint_names) and list(point["ANGLE_UNITS"]["value"]) == ["deg"]
    assert "SCALARS" not in point  # no prismatic joint
    assert list(point["UNITS"]["value"]) == ["mm"] and point["RATE"]["value"][0] == data.rate
    assert points.shape == (len(data), len(labels), 3) and len(point["DESCRIPTIONS"]["value"]) == len(labels)

    m = model.n_markers
    missing = np.isnan(data.markers).any(axis=2)
    assert np.array_equal(residuals[:, :m] < 0, missing) and missing.mean() > 0.2  # NaN kept as invalid
    assert np.array_equal(points[:, :m][~missing], float32_mm(data.markers)[~missing])  # the input, to the float32 bit
    assert (residuals[:, m:] >= 0).all()  # an estimate at every frame
    expected = np.array([model.positions(q) for q in track.q])  # (T, M, 3) [m]
    assert_close(model_markers(model, track), expected, atol=0.0)
    assert_close(points[:, m : 2 * m], expected / 1e-3, atol=FLOAT32_MM)
    angles = read_angles_csv(tmp_path / "angles.csv")
    for j, name in enumerate(model.joint_names):
        assert_close(points[:, 2 * m + j, 0], angles[name], atol=FLOAT32_DEG)
        assert np.all(points[:, 2 * m + j, 1:] == 0.0)


def test_the_model_markers_are_the_tracks_own_models(finger):
    """A track carries the model it was made with (track_recording sets it): its parameters place the markers, not the
    argument's; a model with other markers is refused."""
    model, data, _, track = finger
    assert track.model is model
    longer = model.with_params(model.p * 1.1)
    moved = dataclasses.replace(track, model=longer)
    expected = np.array([longer.positions(q) for q in track.q[:20]])
    assert_close(model_markers(model, moved, np.arange(20)), expected, atol=0.0)
    assert_close(predict_markers(model, moved, np.arange(20)).positions, expected, atol=0.0)
    assert np.abs(expected - model_markers(model, track, np.arange(20))).max() > 1e-3
    with pytest.raises(TrackingError, match="the track's model"):
        model_markers(MarkerModel.from_yaml(CHAIN), track)


def test_c3d_of_a_floating_base_has_its_orientation_and_origin(tmp_path, floating):
    model, data, track = floating
    write_results_c3d(tmp_path / "floating.c3d", model, track, data)
    labels, point, points, residuals = read_c3d_back(tmp_path / "floating.c3d")
    m = model.n_markers
    assert labels[2 * m :] == ["j_rev", "j_pri", "j_cont", "base", "base_origin"]
    assert list(point["ANGLES"]["value"]) == ["j_rev", "j_cont", "base"]
    assert list(point["SCALARS"]["value"]) == ["j_pri"] and list(point["SCALAR_UNITS"]["value"]) == ["mm"]
    values = np.array([model.joint_values(q) for q in track.q])
    assert_close(points[:, labels.index("j_pri"), 0], values[:, 1] / 1e-3, atol=FLOAT32_MM)  # prismatic: mm
    assert_close(points[:, labels.index("j_cont"), 0], np.degrees(values[:, 2]), atol=FLOAT32_DEG)
    euler = points[:, labels.index("base")].astype(float)  # body-fixed X-Y-Z, R = Rx Ry Rz
    assert_close(Rotation.from_euler("XYZ", euler, degrees=True).as_matrix(), Rotation.from_quat(track.q[:, 3:7]).as_matrix(),
                 atol=1e-5)
    assert_close(points[:, labels.index("base_origin")], track.q[:, :3] / 1e-3, atol=FLOAT32_MM)
    assert (residuals[:, m:] >= 0).all()


def test_c3d_of_results_reads_back_as_a_marker_file(tmp_path, finger):
    model, data, _, track = finger
    write_angles(tmp_path / "again.c3d", model, track, data=data)
    back = read_markers(tmp_path / "again.c3d", names=model.marker_names)
    assert back.labels == model.marker_names and len(back) == len(data)
    assert_close(back.times, data.times, atol=1e-12)
    np.testing.assert_array_equal(back.markers, float32_mm(data.markers) * 1e-3)  # NaN where missing, else the float32 mm


def test_frames_before_the_first_marker_have_no_estimate(tmp_path, finger):
    model, data, _, _ = finger
    markers = data.markers[:200].copy()
    markers[:5] = np.nan  # nothing seen yet: the filter has no estimate (q_std inf)
    short = MarkerData(data.times[:200], markers, data.labels, data.rate)
    track = track_recording(model, short)[0]
    assert np.isinf(track.q_std[:5]).all() and np.isfinite(track.q_std[5:]).all()
    write_results_c3d(tmp_path / "late.c3d", model, track, short)
    _, _, _, residuals = read_c3d_back(tmp_path / "late.c3d")
    assert (residuals[:5] < 0).all() and (residuals[5:, model.n_markers :] >= 0).all()
    filled = fill_markers(model, track, short)
    assert not filled.filled[:5].any() and np.isnan(filled.data.markers[:5]).all() and np.isnan(filled.std[:5]).all()
    assert filled.filled[5:].sum() == np.isnan(markers[5:, :, 0]).sum()


def test_c3d_beyond_65535_frames_keeps_every_frame(tmp_path):
    """A made-up 66,000-frame track of the fixed chain (cheap: no filter run), through write_c3d's long-file path."""
    model = MarkerModel.from_yaml(CHAIN)
    n, rate = 66_000, 1000.0
    time = np.arange(n) / rate
    q = np.tile(model.neutral(), (n, 1))
    q[:, 0], q[:, 1] = 0.5 * np.sin(time), 0.05 + 0.01 * np.sin(2 * time)
    q[:, 2], q[:, 3] = np.cos(3 * time), np.sin(3 * time)
    zeros, used = np.zeros((n, model.nv)), np.ones((n, model.n_markers), bool)
    cov = np.broadcast_to(1e-4 * np.eye(model.nv), (n, model.nv, model.nv))
    track = Track(time, q, zeros, zeros, np.full((n, model.nv), 1e-2), np.zeros(n), np.zeros(n, np.int64), used, ~used, cov)
    rng = np.random.default_rng(0)
    markers = rng.normal(0.0, 0.1, (n, model.n_markers, 3))  # the measured markers: any numbers do
    markers[rng.random((n, model.n_markers)) < 0.05] = np.nan
    write_results_c3d(tmp_path / "long.c3d", model, track, MarkerData(time, markers, model.marker_names, rate))
    labels, point, points, residuals = read_c3d_back(tmp_path / "long.c3d")
    assert points.shape[0] == n and point["LONG_FRAMES"]["value"][0] == n
    assert list(point["ANGLES"]["value"]) == ["j_rev", "j_cont"] and list(point["SCALARS"]["value"]) == ["j_pri"]
    m = model.n_markers
    last = model.positions(q[-1]) / 1e-3
    assert_close(points[-1, m : 2 * m], last, atol=FLOAT32_MM)
    assert_close(points[-1, labels.index("j_rev"), 0], np.degrees(q[-1, 0]), atol=FLOAT32_DEG)
    assert np.array_equal(residuals[:, :m] < 0, np.isnan(markers[:, :, 0]))
    seen = ~np.isnan(markers[:, :, 0])
    assert np.array_equal(points[:, :m][seen], float32_mm(markers)[seen])


def test_write_angles_c3d_needs_the_recording(tmp_path, finger):
    model, _, _, track = finger
    with pytest.raises(TrackingError, match="holds the recording's markers"):
        write_angles(tmp_path / "r.c3d", model, track)
    assert not list(tmp_path.iterdir())


def test_rows_off_the_frames_are_refused(finger):
    model, data, _, _ = finger
    grid = track_recording(model, data.head(0.5), output_hz=1000.0)[0]
    with pytest.raises(TrackingError, match="is not a marker frame.*track without `output_hz`"):
        frame_rows(grid, data.head(0.5).times)
    with pytest.raises(TrackingError, match="^output_hz 1000: r.c3d has one row per marker frame.*leave `output_hz` out"):
        check_frame_grid(model, data.times, 1000.0, "r.c3d")
    check_frame_grid(model, data.times, data.rate, "r.c3d")  # the grid is the frames: accepted
    check_frame_grid(model, data.times, None, "r.c3d")


# gap-filled markers --------------------------------------------------------------------------------


def test_filled_markers_keep_the_measured_and_predict_the_missing(finger):
    model, data, _, track = finger
    filled = fill_markers(model, track, data)
    missing = np.isnan(data.markers).any(axis=2)
    assert np.array_equal(filled.data.markers[~missing], data.markers[~missing])  # bit-exact
    assert np.array_equal(filled.filled, missing) and not np.isnan(filled.data.markers).any()
    moved = ~model.root_markers  # a fixed base: m1, m2 on the root link, moved by no joint, have J = 0
    assert np.array_equal(np.all(filled.std > 0, axis=2), missing & moved[None]) and (filled.std[~missing] == 0).all()
    assert (filled.std[missing & ~moved[None]] == 0).all()
    k, i = np.argwhere(missing)[len(np.argwhere(missing)) // 2]
    assert_close(filled.data.markers[k, i], model.positions(track.q[k])[i], atol=0.0)

    h = 1e-6  # d position / d v by central differences on the manifold
    jac = np.stack([(model.positions(pin.integrate(model.pin_model, track.q[k], h * e))[i]
                     - model.positions(pin.integrate(model.pin_model, track.q[k], -h * e))[i]) / (2 * h)
                    for e in np.eye(model.nv)], axis=1)  # (3, nv)
    assert_close(filled.std[k, i], np.sqrt(np.diag(jac @ track.q_cov[k] @ jac.T)), rtol=1e-5)
    assert_close(predict_markers(model, track, [k]).std[0, i], filled.std[k, i], atol=0.0)


@pytest.mark.parametrize("smooth", [False, True], ids=["filter", "smoother"])
def test_filled_predictions_cover_the_truth_at_two_sigma(smooth):
    """30 % occlusion: per coordinate, the clean marker lies within 2σ of the prediction in 85-99 % of the filled samples.

    Over the markers a joint moves (the two on the fixed root have std 0 and no error: left out). Measured
    (5 s at 240 Hz, seeds 0-3, the config's jerk_psd): filter 0.951-0.976, smoother 0.932-0.996 (its y coordinate
    above 0.99 on seeds 1 and 3); this test runs seed 0.
    """
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, truth = simulate(model, seconds=5.0, rate=240.0, noise=0.003, occlusion=0.3, seed=0)
    filtered, smoothed = track_recording(model, data, smooth=smooth)
    filled = fill_markers(model, smoothed if smoothed is not None else filtered, data)
    samples = filled.filled & ~model.root_markers[None]
    error = (filled.data.markers - truth.markers_clean)[samples]  # (F, 3)
    coverage = np.mean(np.abs(error) <= 2 * filled.std[samples], axis=0)
    print(f"2σ coverage of {len(error)} filled samples (x, y, z): {np.round(coverage, 3)}")
    assert len(error) > 1500 and np.all((coverage >= 0.85) & (coverage <= 0.99)), coverage


@pytest.mark.parametrize("ext", [".trc", ".c3d", ".csv", ".npz"])
def test_write_filled_writes_the_markers_and_the_flags_beside(tmp_path, finger, ext):
    model, data, _, track = finger
    filled = fill_markers(model, track, data)
    path = tmp_path / f"gapless{ext}"
    write_filled(path, filled)
    assert filled_flags_path(path) == str(tmp_path / "gapless.filled.npz")
    with np.load(filled_flags_path(path)) as flags:
        assert sorted(flags.files) == ["filled", "labels", "std", "time", "units"]
        assert np.array_equal(flags["filled"], filled.filled) and np.array_equal(flags["std"], filled.std)
        assert tuple(flags["labels"]) == model.marker_names and np.array_equal(flags["time"], data.times)
    back = read_markers(path, names=model.marker_names)
    assert not np.isnan(back.markers).any()
    if ext == ".npz":
        assert np.array_equal(back.markers, filled.data.markers)  # the measured samples to the bit, through the file too
    else:
        assert_close(back.markers, filled.data.markers, atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, "gapless.filled.npz"])


def test_an_interrupt_while_writing_leaves_no_file(tmp_path, finger, monkeypatch):
    model, data, _, track = finger
    filled = fill_markers(model, track, data)
    original = marker_files.write_markers

    def written_then_interrupted(path, data):
        original(path, data)
        raise KeyboardInterrupt

    monkeypatch.setattr(marker_files, "write_markers", written_then_interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_filled(tmp_path / "gapless.trc", filled)
    assert not list(tmp_path.iterdir())


def test_filled_paths_are_checked(tmp_path):
    with pytest.raises(ArticError, match=r"^path .*x\.tsv: unknown marker file type '\.tsv'"):  # the argument's name, not a flag
        check_filled_path(tmp_path / "x.tsv")
    with pytest.raises(ArticError, match="does not exist"):
        check_filled_path(tmp_path / "nowhere" / "x.trc")
    (tmp_path / "dir.trc").mkdir()
    with pytest.raises(ArticError, match="is a folder"):
        check_filled_path(tmp_path / "dir.trc")
    with pytest.raises(ArticError, match="which is"):
        check_filled_path(tmp_path / "a.trc", keep=[str(tmp_path / "a.filled.npz")])
    with pytest.raises(ArticError, match="which is"):
        check_filled_path(tmp_path / "a.trc", keep=[str(tmp_path / "a.trc"), None])
    check_filled_path(tmp_path / "a.filled.npz")  # its flags: a.filled.filled.npz
    check_filled_path(tmp_path / "a.trc", keep=[None, str(tmp_path / "angles.csv")])


# the CLI -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """1.5 s of the index finger at 200 Hz, 30 % occlusion, as an .npz marker file (exact floats): (path, data)."""
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=1.5, rate=200.0, occlusion=0.3, seed=6)
    path = tmp_path_factory.mktemp("rec") / "walk_01.npz"
    write_markers(path, data)
    return path, data


@pytest.mark.parametrize("smooth", [False, True], ids=["filter", "smoother"])
def test_cli_track_writes_the_c3d_and_the_filled_markers(tmp_path, capsys, recording, smooth):
    markers, data = recording
    out, filled_path = tmp_path / "result.c3d", tmp_path / "gapless.trc"
    argv = ["track", "--plugin", "index_finger", "--markers", str(markers), "--out", str(out), "--filled", str(filled_path),
            "--no-tune"] + (["--smooth"] if smooth else [])
    assert main(argv) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}" in said and f"wrote {filled_path}" in said and "gapless.filled.npz" in said
    model = MarkerModel.from_plugin("index_finger")
    filtered, smoothed = track_recording(model, read_markers(markers, names=model.marker_names), smooth=smooth)
    track = smoothed if smoothed is not None else filtered
    labels, point, points, _ = read_c3d_back(out)
    assert points.shape[0] == len(data) and list(point["ANGLES"]["value"]) == list(model.joint_names)
    m = model.n_markers
    assert_close(points[:, m : 2 * m], np.array([model.positions(q) for q in track.q]) / 1e-3, atol=FLOAT32_MM)
    with np.load(filled_flags_path(filled_path)) as flags:
        expected = fill_markers(model, track, data)
        assert np.array_equal(flags["filled"], expected.filled) and expected.filled.mean() > 0.2
        assert_close(flags["std"][expected.filled], expected.std[expected.filled], atol=0.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gapless.filled.npz", "gapless.trc", "result.c3d"]


def test_cli_track_refine_puts_the_refined_models_markers_in_the_results(tmp_path):
    """A subject 15 % longer than the config, offsets 3 mm off: with --refine the C3D's <name>_model markers and the
    gap-filled samples come from the refined model, so they sit nearer the measured and the true markers than without."""
    model = MarkerModel.from_yaml(INDEX_FINGER)
    p, prm = model.p.copy(), model.params
    p[prm.segments] *= 1.15
    p[prm.offsets] += np.random.default_rng(0).normal(0.0, 0.003, prm.offsets.stop - prm.offsets.start)
    data, truth = simulate(model, seconds=2.0, rate=240.0, noise=0.002, occlusion=0.2, seed=5, params=p)
    markers = tmp_path / "trial.npz"
    write_markers(markers, data)
    m = model.n_markers
    fit, gap = {}, {}
    for refine in (False, True):
        out, filled = tmp_path / f"result_{refine}.c3d", tmp_path / f"filled_{refine}.npz"
        assert main(["track", "--plugin", "index_finger", "--markers", str(markers), "--out", str(out), "--filled", str(filled),
                     "--no-tune"] + (["--refine"] if refine else [])) == 0
        points = read_c3d_back(out)[2] * 1e-3  # [m]
        fit[refine] = np.sqrt(np.nanmean(np.sum((points[:, :m] - points[:, m : 2 * m]) ** 2, axis=2)))  # measured vs model [m]
        with np.load(filled_flags_path(filled)) as flags:
            holes = flags["filled"]
        filled_markers = read_markers(filled, names=model.marker_names).markers
        gap[refine] = np.sqrt(np.mean(np.sum((filled_markers[holes] - truth.markers_clean[holes]) ** 2, axis=1)))
    assert fit[True] < 0.75 * fit[False], fit  # measured 3.4 mm against 5.7 mm (2 mm noise: sqrt(3) x 2 = 3.5 mm)
    assert gap[True] < 0.5 * gap[False], gap  # measured 1.0 mm against 4.9 mm from the true clean markers


def test_cli_c3d_with_output_hz_at_the_frame_rate_is_accepted(tmp_path, recording):
    markers, data = recording
    out = tmp_path / "result.c3d"
    assert main(["track", "--plugin", "index_finger", "--markers", str(markers), "--out", str(out), "--no-tune",
                 "--output-hz", str(data.rate)]) == 0
    assert read_c3d_back(out)[2].shape[0] == len(data)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--filled", "{tmp}/gapless.tsv"], "--filled {tmp}/gapless.tsv: unknown marker file type '.tsv'"),
        (["--filled", "{tmp}/nowhere/gapless.trc"], "does not exist"),
        (["--filled", "{tmp}"], "unknown marker file type ''"),
        (["--filled", "{tmp}/angles.trc", "--out", "{tmp}/angles.filled.npz"], "which is"),
        (["--filled", "{markers}"], "--filled {markers}: would write {markers}, which is"),
        (["--out", "{tmp}/result.c3d", "--output-hz", "1000"], "--output-hz 1000: --out {tmp}/result.c3d has one row per marker frame"),
        (["--filled", "{tmp}/gapless.trc", "--output-hz", "50"], "--output-hz 50: --filled"),
        (["--out", "{tmp}/nowhere/result.c3d"], "does not exist"),
        (["--out", "{tmp}/result.c3d", "--source", "udp://127.0.0.1:9"], "not a live --source"),
        (["--filled", "{tmp}/gapless.trc", "--source", "udp://127.0.0.1:9"], "not a live --source"),
    ],
)
def test_cli_refuses_bad_outputs_before_any_work(tmp_path, capsys, recording, extra, message):
    markers, _ = recording
    extra = [a.format(tmp=tmp_path, markers=markers) for a in extra]
    argv = ["track", "--plugin", "index_finger", "--out", str(tmp_path / "angles.csv")] + extra
    if "--source" not in extra:
        argv += ["--markers", str(markers)]
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and message.format(tmp=tmp_path, markers=markers) in err[0], err
    assert "jerk_psd" not in captured.out and "rows," not in captured.out  # no tuning, no tracking
    assert not list(tmp_path.iterdir()) and os.path.isfile(markers)


# batch ------------------------------------------------------------------------------------------


def test_batch_writes_a_c3d_of_results_per_trial(tmp_path, recording):
    from artic_est.batch.manifest import Trial
    from artic_est.batch.plan import Options, run_batch

    markers, data = recording
    trial = Trial("walk_01", str(markers), str(INDEX_FINGER), None)
    results = run_batch([trial], tmp_path / "out", Options(ext=".c3d", tune=False))
    assert [r.status for r in results] == ["ok"]
    labels, point, points, _ = read_c3d_back(tmp_path / "out" / "walk_01.c3d")
    assert points.shape[0] == len(data) and labels[-4:] == list(point["ANGLES"]["value"])
    with pytest.raises(ArticError, match="one row per marker frame"):
        run_batch([trial], tmp_path / "hz", Options(ext=".c3d", output_hz=1000.0))
    assert not (tmp_path / "hz").exists()
