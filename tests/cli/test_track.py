"""`artic-est track` as a user runs it: the embedded demo, recordings, output files, bad input."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.sources import simulate, write_markers
from artic_est.sources.base import MarkerData
from artic_est.sources.sim import truth_path, write_truth

from conftest import CHAIN_FLOATING, INDEX_FINGER, INDEX_FINGER_URDF


def _rows(path):
    with open(path) as handle:
        lines = [line for line in handle if not line.startswith("#")]
    return list(csv.DictReader(lines))


def test_embedded_demo_prints_the_summary_and_writes_angles(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["track", "--urdf", str(INDEX_FINGER_URDF)]) == 0
    out = capsys.readouterr().out
    assert "simulated 4800 frames" in out and "µs per marker frame" in out
    for joint in ("mcp_abd", "mcp_flex", "pip_flex", "dip_flex"):
        line = next(line for line in out.splitlines() if line.startswith(joint))
        rmse, coverage = float(line.split()[1]), float(line.split()[-1])
        assert rmse < 10.0 and 0.85 <= coverage <= 0.99, line
    rows = _rows(tmp_path / "angles.csv")
    assert len(rows) == 4800
    assert list(rows[0]) == ["time", "mcp_abd", "mcp_abd_std", "mcp_flex", "mcp_flex_std", "pip_flex", "pip_flex_std",
                             "dip_flex", "dip_flex_std", "nis", "markers_used"]


def test_a_model_calibrated_from_n_frames_is_refined_on_the_recording_unless_told_not_to(tmp_path, capsys):
    """After `calibrate --frames 20`, `track` refines the model on the recording it tracks (said in one line; the
    refined parameters place the results' markers); `--no-refine` tracks it as calibrated."""
    model = MarkerModel.from_yaml(INDEX_FINGER)
    rom, trial = tmp_path / "rom.npz", tmp_path / "trial.npz"
    write_markers(rom, simulate(model, seconds=2.0, rate=240.0, noise=0.003, occlusion=0.1, seed=41)[0])
    write_markers(trial, simulate(model, seconds=2.0, rate=240.0, noise=0.003, occlusion=0.1, seed=42)[0])
    calib = tmp_path / "calib.yaml"
    assert main(["calibrate", "--config", str(INDEX_FINGER), "--markers", str(rom), "--frames", "20", "--out", str(calib)]) == 0
    capsys.readouterr()
    outputs = {}
    for flags in ([], ["--no-refine"]):
        out = tmp_path / f"angles{len(flags)}.npz"
        assert main(["track", "--config", str(calib), "--markers", str(trial), "--out", str(out), *flags]) == 0
        outputs[bool(flags)] = np.load(out)["q"]
        assert ("refining the model on this recording" in capsys.readouterr().out) is not bool(flags)
    assert not np.allclose(outputs[False], outputs[True], atol=1e-4)  # the refined model tracks otherwise


def test_recording_with_truth_smoothed_in_degrees_at_the_prediction_rate(tmp_path, capsys):
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, truth = simulate(model, seconds=2.0, rate=480.0, occlusion=0.1, seed=3)
    markers = tmp_path / "trial.c3d"
    write_markers(markers, data)
    write_truth(truth_path(markers), truth)
    out = tmp_path / "angles.csv"
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--out", str(out),
                 "--smooth", "--degrees", "--output-hz", "1000"]) == 0
    assert "2σ coverage" in capsys.readouterr().out  # scored against the truth beside the file
    assert out.read_text().startswith("# units: deg\n")
    rows = _rows(out)
    times = np.array([float(r["time"]) for r in rows])
    assert np.allclose(np.diff(times), 1e-3, atol=1e-9)
    flexion = np.array([float(r["mcp_flex"]) for r in rows])
    true = np.degrees(np.interp(times, truth.time, truth.q[:, model.joint_tangent_index("mcp_flex")]))
    assert np.sqrt(np.mean((flexion - true)[500:] ** 2)) < 2.0


def test_output_hz_alone_is_the_configs_prediction_rate(tmp_path):
    config = tmp_path / "finger.yaml"
    text = INDEX_FINGER.read_text()
    assert "predict_hz: 1000" in text
    config.write_text(text.replace("predict_hz: 1000", "predict_hz: 250").replace("urdf: ", f"urdf: {INDEX_FINGER.parent}/"))
    data, _ = simulate(MarkerModel.from_yaml(INDEX_FINGER), seconds=1.0, rate=480.0, seed=2)
    markers = tmp_path / "trial.csv"
    write_markers(markers, data)
    out = tmp_path / "angles.csv"
    assert main(["track", "--config", str(config), "--markers", str(markers), "--out", str(out), "--no-tune", "--output-hz"]) == 0
    times = np.array([float(r["time"]) for r in _rows(out)])
    assert len(times) > 200 and np.allclose(np.diff(times), 1 / 250, atol=1e-9)


def test_floating_base_columns_and_npz(tmp_path):
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    data, _ = simulate(model, seconds=1.0, rate=200.0, seed=1)
    markers = tmp_path / "trial.npz"
    write_markers(markers, data)
    out = tmp_path / "angles.npz"
    assert main(["track", "--config", str(CHAIN_FLOATING), "--markers", str(markers), "--out", str(out), "--no-tune"]) == 0
    result = np.load(out)
    assert result["q"].shape == (200, model.nq) and result["q_std"].shape == (200, model.nv)
    assert np.allclose(np.linalg.norm(np.c_[result["base_qx"], result["base_qy"], result["base_qz"], result["base_qw"]], axis=1), 1.0)
    assert {"base_x_std", "base_rz_std", "nis", "markers_used"} <= set(result.files)
    q_cov = result["q_cov"]
    assert q_cov.shape == (200, model.nv, model.nv)
    assert np.allclose(np.sqrt(np.einsum("kii->ki", q_cov[1:])), result["q_std"][1:])


@pytest.mark.parametrize(
    "content, fragment",
    [
        ("", "empty"),
        ("time,m1_x,m1_y,m1_z\n0.0,0.01,0.02,0.03\n0.01,0.01,0.02,0.03\n0.005,0.01,0.02,0.03\n0.02,0.01,0.02,0.03\n", "backwards"),
        ("time,m1_x,m1_y,m1_z\n0.0,0.01,0.02,inf\n0.01,0.01,0.02,0.03\n", "inf"),
        ("time,m1_x,m1_y,m1_z\n0.0,0.01,abc,0.03\n0.01,0.01,0.02,0.03\n", "line 2"),
    ],
    ids=["empty", "time-backwards", "inf", "non-numeric"],
)
def test_bad_recordings_give_one_line_and_no_output(tmp_path, capsys, content, fragment):
    markers = tmp_path / "bad.csv"
    markers.write_text(content)
    out = tmp_path / "angles.csv"
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len([line for line in err if line.startswith("error:")]) == 1 and fragment in err[-1], err
    assert not out.exists()


def test_markers_in_mm_read_as_metres_are_refused(tmp_path, capsys):
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=0.5, rate=100.0, seed=2)
    markers = tmp_path / "mm.npz"
    write_markers(markers, MarkerData(data.times, data.markers * 1000.0, data.labels, data.rate))
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--out", str(tmp_path / "a.csv")]) == 2
    assert "mm" in capsys.readouterr().err


def _refused_before_any_work(capsys, argv: list[str], out) -> str:
    """Run the CLI; assert exit 2, one error line, no tuning line and no output file; return the line."""
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "jerk_psd" not in captured.out and not out.exists(), (err, captured.out)
    return err[0]


@pytest.mark.parametrize("command", ["track", "calibrate"])
def test_a_recording_with_no_marker_seen_is_refused_before_any_work(tmp_path, capsys, command):
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=0.5, rate=100.0, seed=2)
    markers = tmp_path / "unseen.npz"
    write_markers(markers, MarkerData(data.times, np.full_like(data.markers, np.nan), data.labels, data.rate))
    out = tmp_path / ("angles.csv" if command == "track" else "calib.yaml")
    line = _refused_before_any_work(capsys, [command, "--config", str(INDEX_FINGER), "--markers", str(markers)], out)
    assert "none of the model's 7 markers is seen in any of its 50 frames" in line


def test_an_output_rate_whose_track_would_not_fit_in_memory_is_refused_before_any_work(tmp_path, capsys):
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=0.5, rate=100.0, seed=2)
    markers = tmp_path / "trial.npz"
    write_markers(markers, data)
    argv = ["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--output-hz", "1e12"]
    line = _refused_before_any_work(capsys, argv, tmp_path / "angles.csv")
    assert "--output-hz: 1e+12 Hz over 0.49 s" in line and "GiB; give a rate of at most" in line


def test_library_errors_name_the_flag_on_the_command_line(tmp_path, capsys):
    """The library names its argument (zmq_url); track's error names the flag instead."""
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=0.5, rate=100.0, seed=2)
    markers = tmp_path / "trial.npz"
    write_markers(markers, data)
    argv = ["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--no-tune", "--replay", "--zmq-url", "nowhere"]
    line = _refused_before_any_work(capsys, argv, tmp_path / "angles.csv")
    assert line.startswith("error: --zmq-url: 'nowhere' is not a ZeroMQ address"), line


def test_a_truncated_export_is_refused_by_track_unless_allowed(tmp_path, capsys):
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=0.5, rate=100.0, seed=2)
    whole = tmp_path / "whole.trc"
    write_markers(whole, data)
    lines = whole.read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.trc"
    cut.write_text("".join(lines[:-10]))  # the header still announces 50 frames
    out = tmp_path / "angles.csv"
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(cut), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NumFrames is 50 but the file has 40 rows: it looks truncated" in err[0], err
    assert err[0].endswith("export it again, or pass --allow-truncated to read the 40 rows")
    assert not out.exists()
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(cut), "--out", str(out), "--allow-truncated"]) == 0
    assert len(_rows(out)) == 40


@pytest.mark.parametrize(
    "flags, fragment",
    [
        (["--out", "angles.txt"], "unknown angles format '.txt'"),
        (["--out", "no_such_folder/angles.csv"], "does not exist"),
        (["--plot", "fig.gif"], "unknown figure format '.gif'"),
        (["--output-hz", "0"], "--output-hz: 0.0 is not a positive rate"),
    ],
    ids=["extension", "folder", "figure", "rate"],
)
def test_bad_outputs_are_refused_before_any_work(tmp_path, capsys, monkeypatch, flags, fragment):
    """The recording does not even exist: the outputs are checked first, in one line, exit 2, nothing written."""
    monkeypatch.chdir(tmp_path)
    code = main(["track", "--plugin", "index_finger", "--markers", str(tmp_path / "absent.c3d"), *flags])
    err = capsys.readouterr().err.strip()
    assert code == 2 and fragment in err and "\n" not in err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("message", "worded"),
    [
        ("url udp://h:1: cannot listen", "--source udp://h:1: cannot listen"),
        ("swaps: 1 marker; give `swaps=0`", "--swaps: 1 marker; give --swaps 0"),
        ("f.trc: truncated; pass `allow_truncated` to read it", "f.trc: truncated; pass --allow-truncated to read it"),
        ("urls: `order=model` or `url`", "urls: `order=model` or --source"),
    ],
)
def test_flag_names_words_a_library_error_with_the_flags(message, worded):
    """The commands' re-wording (cli.common.flag_names): an argument leading or in backquotes, alone or `name=value`."""
    from artic_est.cli.common import flag_names
    from artic_est.errors import MarkerDataError

    flags = {"url": "--source", "swaps": "--swaps", "allow_truncated": "--allow-truncated"}
    with pytest.raises(MarkerDataError) as error, flag_names(flags):
        raise MarkerDataError(message)
    assert str(error.value) == worded
