"""`artic-est calibrate`: the calibrated YAML the library writes for the same frames, and --frames refused in one line."""

from __future__ import annotations

import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.cli import main
from artic_est.files.angles import write_calibrated_yaml
from artic_est.sources import read_markers, simulate, write_markers

from batch_trials import same_calibration
from conftest import INDEX_FINGER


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
