"""`artic-est calibrate`: the calibrated YAML the library writes for the same frames, calibrated again through --config,
--frames and bad markers refused in one line with no file left."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.cli import main
from artic_est.files.angles import write_calibrated_yaml
from artic_est.sources import MarkerData, read_markers, simulate, write_markers

from batch_trials import same_calibration
from conftest import INDEX_FINGER, assert_close
from subjects import recording


def test_calibrate_writes_what_the_library_writes_and_prints_its_summary(tmp_path, capsys) -> None:
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=1.0, rate=240.0, occlusion=0.1, seed=5)
    markers, out = tmp_path / "rom.npz", tmp_path / "calib.yaml"
    write_markers(markers, data)
    assert main(["calibrate", "--config", str(INDEX_FINGER), "--markers", str(markers), "--frames", "20", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    read = read_markers(markers, names=model.marker_names)
    result = calibrate(model, read.markers, frames=20, times=read.times)
    write_calibrated_yaml(tmp_path / "library.yaml", result, model.config)
    same_calibration(out, tmp_path / "library.yaml")
    assert result.summary().splitlines()[0] in printed and printed.rstrip().endswith(f"wrote {out}")
    assert MarkerModel.from_yaml(out).config.calibration["frames"] == [int(k) for k in result.frames]


@pytest.mark.parametrize(("frames", "says"), [("0", "0 is not a frame count"), ("many", "'many' is not a frame count")])
def test_a_bad_frame_count_is_refused_by_the_parser(tmp_path, capsys, frames: str, says: str) -> None:
    out = tmp_path / "calib.yaml"
    with pytest.raises(SystemExit) as exited:
        main(["calibrate", "--config", str(INDEX_FINGER), "--markers", str(tmp_path / "absent.npz"), "--frames", frames, "--out", str(out)])
    assert exited.value.code == 2 and says in capsys.readouterr().err and not out.exists()


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_cli_calibrate_round_trip(finger, calibrated, tmp_path, capsys):
    markers, result = calibrated
    recording_path = tmp_path / "trial.npz"
    write_markers(recording_path, MarkerData(np.arange(len(markers)) / 100.0, markers, finger.marker_names, 100.0))
    out = tmp_path / "calib.yaml"
    code = main(["calibrate", "--config", str(INDEX_FINGER), "--markers", str(recording_path), "--frames", "20", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "pip_flex.length" in captured.out and "prior-decided" in captured.out and f"wrote {out}" in captured.out
    loaded = MarkerModel.from_yaml(out)
    rest = slice(loaded.params.segments.start, None)
    assert_close(loaded.p[rest], result.params[rest], atol=1e-5)
    # and again through --config with the calibrated file, robust
    out2 = tmp_path / "calib2.yaml"
    code = main(["calibrate", "--config", str(out), "--markers", str(recording_path), "--robust", "--frames", "25", "--out", str(out2)])
    assert code == 0
    assert len(MarkerModel.from_yaml(out2).config.calibration["frames"]) == 25


def test_cli_bad_input_leaves_no_file(finger, tmp_path, capsys):
    rng = np.random.default_rng(12)
    _, clean = recording(finger, finger.p, 5, rng)
    wrong = tmp_path / "wrong.npz"
    write_markers(wrong, MarkerData(np.arange(5) / 100.0, clean, tuple(f"x{i}" for i in range(7)), 100.0))
    out = tmp_path / "calib.yaml"
    assert main(["calibrate", "--plugin", "index_finger", "--markers", str(wrong), "--out", str(out)]) == 2
    assert "no marker label in common" in capsys.readouterr().err
    one = tmp_path / "one.npz"
    write_markers(one, MarkerData(np.zeros(1), clean[:1], finger.marker_names, 100.0))
    assert main(["calibrate", "--plugin", "index_finger", "--markers", str(one), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("error: markers: 1 usable frame(s)")
    assert not out.exists()
