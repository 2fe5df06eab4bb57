"""One trial's work in a worker: it writes what `track` (and `calibrate`) would, track flags carried over, a calibration per trial."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.sources import simulate, write_markers
from artic_est.sources.base import MarkerData

from batch_trials import FINGER, NOISE_M, record, record_trials, same_calibration, summary
from conftest import INDEX_FINGER


@pytest.fixture
def trials(tmp_path) -> Path:
    """Three short finger recordings, data/t0.c3d .. t2.c3d."""
    return record_trials(tmp_path)


def test_three_trials_write_what_track_writes_and_a_plausible_summary(tmp_path, trials, capsys):
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in printed[:3]] == ["[1/3] t0", "[2/3] t1", "[3/3] t2"]  # in process: in order
    assert printed[-1] == f"3 trials ok -> {out / 'summary.csv'}"
    rows = summary(out)
    markers = MarkerModel.from_yaml(INDEX_FINGER).marker_names
    assert list(rows[0]) == ["trial", "status", "frames", "seconds", "nis_mean", "markers_used"] + [f"rms_{m}" for m in markers]
    for name, row in zip(("t0", "t1", "t2"), rows):
        assert row["trial"] == name and row["status"] == "ok" and row["frames"] == "360", row
        assert 0.7 < float(row["nis_mean"]) < 1.4 and 5.5 < float(row["markers_used"]) <= 7.0, row
        rms = np.array([float(row[f"rms_{m}"]) for m in markers])  # 3-D distance: about sqrt(3) sigma
        assert np.all((rms > NOISE_M) & (rms < 2.5 * NOISE_M)), rms
        assert float(row["seconds"]) > 0
        reference = tmp_path / f"{name}.track.csv"
        assert main(["track", "--config", FINGER, "--markers", str(trials / f"{name}.c3d"), "--out", str(reference)]) == 0
        assert (out / f"{name}.csv").read_bytes() == reference.read_bytes()
    assert sorted(p.name for p in out.iterdir()) == ["summary.csv", "t0.csv", "t0.log", "t1.csv", "t1.log", "t2.csv", "t2.log"]
    assert "trials, " not in capsys.readouterr().err  # no progress bar: stderr is not a terminal


def test_track_flags_and_formats_carry_over(tmp_path, trials):
    out = tmp_path / "out"
    flags = ["--smooth", "--degrees", "--no-tune", "--output-hz", "100"]
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "t0.c3d"), "--out-dir", str(out), "--format", "npz", *flags]) == 0
    reference = tmp_path / "t0.npz"
    assert main(["track", "--config", FINGER, "--markers", str(trials / "t0.c3d"), "--out", str(reference), *flags]) == 0
    with np.load(out / "t0.npz") as got, np.load(reference) as expected:
        assert sorted(got.files) == sorted(expected.files)
        for key in expected.files:
            np.testing.assert_array_equal(got[key], expected[key])


def test_calibrate_on_writes_one_calibration_that_every_trial_uses(tmp_path, trials, capsys):
    static = record(tmp_path / "static.c3d", seconds=1.0, seed=7)
    out = tmp_path / "out"
    argv = ["--config", FINGER, "--markers", str(trials / "t*.c3d"), "--out-dir", str(out), "--calibrate", "--calibrate-on", str(static)]
    assert main(["batch", *argv, "--frames", "20"]) == 0
    assert f"calibration on static.c3d: ok -> {out / 'calibration.yaml'}" in capsys.readouterr().out
    trial_files = [f"t{k}.{ext}" for k in range(3) for ext in ("csv", "log")]
    assert sorted(p.name for p in out.iterdir()) == ["calibration.yaml", "summary.csv", *trial_files]
    alone = tmp_path / "calib.yaml"
    assert main(["calibrate", "--config", FINGER, "--markers", str(static), "--frames", "20", "--out", str(alone)]) == 0
    same_calibration(out / "calibration.yaml", alone)
    reference = tmp_path / "t1.csv"
    assert main(["track", "--config", str(alone), "--markers", str(trials / "t1.c3d"), "--out", str(reference)]) == 0
    assert (out / "t1.csv").read_bytes() == reference.read_bytes()


def test_calibrate_solves_each_trial_on_its_own_and_a_failed_calibration_fails_only_its_trial(tmp_path, trials, capsys):
    model = MarkerModel.from_yaml(INDEX_FINGER)
    data, _ = simulate(model, seconds=1.0, rate=240.0, noise=NOISE_M, seed=4)
    blind = data.markers.copy()
    blind[:, -1] = np.nan  # trackable, but calibration cannot place a marker never seen
    write_markers(trials / "blind.csv", MarkerData(data.times, blind, data.labels, data.rate))
    out = tmp_path / "out"
    argv = ["batch", "--config", FINGER, "--markers", str(trials / "t0.c3d"), str(trials / "t1.c3d"), str(trials / "blind.csv"),
            "--out-dir", str(out), "--calibrate", "--frames", "20"]
    assert main(argv) == 1
    printed = capsys.readouterr().out
    rows = {row["trial"]: row for row in summary(out)}
    assert rows["blind"]["status"].startswith(f"calibration on {trials / 'blind.csv'}: markers: model marker(s) ['m7'] have no data")
    assert "blind: failed: calibration on" in printed
    assert not (out / "blind.csv").exists() and not (out / "blind.calib.yaml").exists()  # never tracked uncalibrated
    log = (out / "blind.log").read_text().splitlines()  # why, in its log
    assert log[2].startswith(f"== calibration on {trials / 'blind.csv'} ({os.path.abspath(FINGER)}) -> {out / 'blind.calib.yaml'}: failed")
    assert log[3].startswith("error: markers: model marker(s) ['m7'] have no data")
    assert log[-1].startswith('result: {"status": "calibration on')
    log = (out / "t0.log").read_text()  # what calibrate, then track, would have printed
    for line in ("parameter                   initial  calibrated", "20 frames, cost ", "rms residual [mm]: m1 ",
                 f"wrote {out / 't0.calib.yaml'}\n== tracking {trials / 't0.c3d'} on {out / 't0.calib.yaml'}\njerk_psd x "):
        assert line in log, (line, log)
    for name in ("t0", "t1"):
        assert rows[name]["status"] == "ok"
        alone = tmp_path / f"{name}.yaml"
        assert main(["calibrate", "--config", FINGER, "--markers", str(trials / f"{name}.c3d"), "--frames", "20", "--out", str(alone)]) == 0
        same_calibration(out / f"{name}.calib.yaml", alone)
        reference = tmp_path / f"{name}.csv"
        calibrated = str(out / f"{name}.calib.yaml")
        assert main(["track", "--config", calibrated, "--markers", str(trials / f"{name}.c3d"), "--out", str(reference)]) == 0
        assert (out / f"{name}.csv").read_bytes() == reference.read_bytes()
