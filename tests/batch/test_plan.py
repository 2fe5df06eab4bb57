"""The batch's plan: a failed trial is its row and the others go on, outputs never over inputs, the skip rule on a rerun."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from artic_est.batch.manifest import glob_trials
from artic_est.batch.plan import Options, run_batch
from artic_est.cli import main
from artic_est.errors import ArticError

from batch_trials import FINGER, mtimes, record, record_trials, statuses, summary, timeless
from conftest import INDEX_FINGER


@pytest.fixture
def trials(tmp_path) -> Path:
    """Three short finger recordings, data/t0.c3d .. t2.c3d."""
    return record_trials(tmp_path)


def test_a_broken_file_is_its_row_and_the_others_go_on(tmp_path, trials, capsys):
    (trials / "broken.c3d").write_bytes(b"not a c3d at all")
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines()[-1] == f"error: 1 of 4 trials failed (their rows in {out / 'summary.csv'} say why)"
    rows = {row["trial"]: row for row in summary(out)}
    assert rows["broken"]["status"].startswith(f"{trials / 'broken.c3d'}: not a C3D file")
    assert rows["broken"]["frames"] == "" and rows["broken"]["nis_mean"] == "" and rows["broken"]["rms_m1"] == ""
    assert [rows[t]["status"] for t in ("t0", "t1", "t2")] == ["ok"] * 3
    assert "[1/4] broken: failed: " in captured.out
    assert not (out / "broken.csv").exists() and (out / "t2.csv").exists()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--markers", "{data}/t*.csv", "--out-dir", "{data}"], "trial 't0': would write {data}/t0.csv over the markers of trial 't0'"),
        (["--markers", "{data}/*.c3d", "--out-dir", "{link}", "--format", "c3d"], "trial 'm0': would write {link}/m0.c3d over the markers"),
        (["--markers", "{data}/*.c3d", "--config", "{data}/calibration.yaml", "--calibrate-on", "{data}/t0.csv"],
         "trial 'm0': would write {data}/calibration.yaml over the model of trial 'm0'"),
        (["--markers", "{data}/*.c3d", "--calibrate-on", "{data}/m1.csv"],
         "trial 'm1': would write {data}/m1.csv over the recording trial 'm0' is calibrated on"),
        (["--manifest", "{data}/summary.csv"], "the batch: would write {data}/summary.csv over an input"),
    ],
    ids=["markers", "markers-through-a-link", "config", "calibrated-on", "manifest"],
)
def test_an_out_dir_that_would_overwrite_an_input_exits_2_before_any_work(tmp_path, capsys, flags, message):
    data = tmp_path / "data"
    for name in ("t0.csv", "t1.csv", "m0.c3d", "m1.c3d", "m1.csv"):
        record(data / name, seed=len(name))
    (data / "calibration.yaml").write_text(INDEX_FINGER.read_text().replace("urdf: ../..", f"urdf: {INDEX_FINGER.parent}/../.."))
    (data / "summary.csv").write_text("markers\nm0.c3d\n")  # a manifest
    (tmp_path / "link").symlink_to(data)
    before = {p.name: p.stat().st_mtime_ns for p in data.iterdir()}
    fill = {"data": data, "link": tmp_path / "link"}
    argv = ["batch", *([] if "--config" in flags else ["--config", FINGER]), *(f.format(**fill) for f in flags)]
    assert main(argv + ([] if "--out-dir" in flags else ["--out-dir", str(data)])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message.format(**fill) in err[0], err
    assert err[0].endswith("; give another --out-dir, apart from the inputs"), err
    assert {p.name: p.stat().st_mtime_ns for p in data.iterdir()} == before  # nothing written, nothing touched


def test_run_batch_names_its_argument_not_a_flag(tmp_path, trials):
    """The library's wording (the CLI's is above): the argument, out_dir."""
    with pytest.raises(ArticError, match=r"trial 't0': would write .*t0\.c3d over the markers of trial 't0'.*give another `out_dir`"):
        run_batch(glob_trials([str(trials / "*.c3d")], FINGER), trials, Options(ext=".c3d"))
    with pytest.raises(ArticError, match=r"the batch: would write .*summary\.csv over an input"):
        run_batch(glob_trials([str(trials / "*.c3d")], FINGER), tmp_path, Options(), inputs=[tmp_path / "summary.csv"])
    assert not (tmp_path / "summary.csv").exists() and sorted(p.name for p in trials.iterdir()) == ["t0.c3d", "t1.c3d", "t2.c3d"]


def test_a_rerun_skips_what_is_up_to_date_redoes_what_changed_and_force_redoes_all(tmp_path, trials, capsys):
    out = tmp_path / "out"
    argv = ["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out), "--calibrate", "--frames", "20",
            "--plots"]
    assert main(argv) == 0
    first, made = summary(out), mtimes(out)
    assert len(made) == 3 * 4  # angles, calibration, figure, log
    capsys.readouterr()
    assert main(argv) == 0  # nothing to do: every row read back from its log, no file touched
    printed = capsys.readouterr().out.splitlines()
    assert printed == [f"[{k + 1}/3] t{k}: ok (up to date), 360 frames" + printed[k].split("360 frames")[1] for k in range(3)] + [
        f"3 trials ok (3 up to date) -> {out / 'summary.csv'}"]
    assert mtimes(out) == made
    assert summary(out) == [{**row, "status": "ok (up to date)"} for row in first]
    os.utime(trials / "t1.c3d")  # t1's markers changed: t1 alone redone, calibration included
    assert main(argv) == 0
    assert statuses(out) == {"t0": "ok (up to date)", "t1": "ok", "t2": "ok (up to date)"}
    now = mtimes(out)
    assert {name for name in made if now[name] != made[name]} == {"t1.csv", "t1.calib.yaml", "t1.png", "t1.log"}
    assert timeless(summary(out))[1] == timeless(first)[1]
    assert main([*argv, "--force"]) == 0
    assert set(statuses(out).values()) == {"ok"} and all(mtimes(out)[name] != now[name] for name in now)
    assert timeless(summary(out)) == timeless(first)
    (out / "t2.png").unlink()  # an output gone: that trial redone
    assert main(argv) == 0
    assert statuses(out) == {"t0": "ok (up to date)", "t1": "ok (up to date)", "t2": "ok"}
    assert main([*argv, "--degrees"]) == 0  # a flag that shapes the outputs: every trial redone
    assert set(statuses(out).values()) == {"ok"}


def test_a_rerun_keeps_a_shared_calibration_that_is_up_to_date(tmp_path, trials, capsys):
    static = record(tmp_path / "static.c3d", seconds=1.0, seed=7)
    out = tmp_path / "out"
    argv = ["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out), "--calibrate-on", str(static),
            "--frames", "20"]
    assert main(argv) == 0
    made = mtimes(out)
    os.utime(trials / "t0.c3d")
    capsys.readouterr()
    assert main(argv) == 0
    assert "calibration on" not in capsys.readouterr().out  # not solved again
    assert statuses(out) == {"t0": "ok", "t1": "ok (up to date)", "t2": "ok (up to date)"}
    now = mtimes(out)
    assert {name for name in made if now[name] != made[name]} == {"t0.csv", "t0.log"}
    log = (out / "t0.log").read_text()
    assert "(kept: up to date since an earlier run)\nparameter " in log and f"wrote {out / 'calibration.yaml'}" in log
    os.utime(static)  # the calibration's recording changed: solved again, every trial redone on it
    assert main(argv) == 0
    assert f"calibration on static.c3d: ok -> {out / 'calibration.yaml'}" in capsys.readouterr().out
    assert set(statuses(out).values()) == {"ok"} and all(mtimes(out)[name] != now[name] for name in now)
