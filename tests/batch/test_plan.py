"""`artic-est batch` as a user runs it: a glob or a manifest of trials, calibrated or not, in process, loky or dask."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from artic_est.batch.manifest import Trial, glob_trials
from artic_est.batch.plan import Options, run_batch
from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import ArticError
from artic_est.sources import simulate, write_markers
from artic_est.sources.base import MarkerData

from conftest import CHAIN, INDEX_FINGER

NOISE_M = 0.003
FINGER = str(INDEX_FINGER)


def _record(path: Path, config=INDEX_FINGER, seconds: float = 1.5, rate: float = 240.0, seed: int = 0, **changes) -> Path:
    model = MarkerModel.from_yaml(config)
    data, _ = simulate(model, seconds=seconds, rate=rate, noise=NOISE_M, occlusion=0.1, seed=seed, **changes)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_markers(path, data)
    return path


def _summary(folder: Path) -> list[dict[str, str]]:
    with open(folder / "summary.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _mtimes(folder: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir() if p.name != "summary.csv"}


def _statuses(folder: Path) -> dict[str, str]:
    return {row["trial"]: row["status"] for row in _summary(folder)}


def _timeless(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "seconds"} for row in rows]


def _same_calibration(a: Path, b: Path) -> None:
    """Two calibrated YAMLs equal but for the solver's wall time and the urdf path (relative to each file)."""

    def keep(path: Path) -> list[str]:
        return [line for line in path.read_text().splitlines() if not line.lstrip().startswith(("solver_s:", "urdf:"))]

    assert keep(a) == keep(b)


@pytest.fixture
def trials(tmp_path) -> Path:
    """Three short finger recordings, data/t0.c3d .. t2.c3d."""
    for seed in range(3):
        _record(tmp_path / "data" / f"t{seed}.c3d", seed=seed)
    return tmp_path / "data"


def test_three_trials_write_what_track_writes_and_a_plausible_summary(tmp_path, trials, capsys):
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in printed[:3]] == ["[1/3] t0", "[2/3] t1", "[3/3] t2"]  # in process: in order
    assert printed[-1] == f"3 trials ok -> {out / 'summary.csv'}"
    rows = _summary(out)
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


def test_a_broken_file_is_its_row_and_the_others_go_on(tmp_path, trials, capsys):
    (trials / "broken.c3d").write_bytes(b"not a c3d at all")
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines()[-1] == f"error: 1 of 4 trials failed (their rows in {out / 'summary.csv'} say why)"
    rows = {row["trial"]: row for row in _summary(out)}
    assert rows["broken"]["status"].startswith(f"{trials / 'broken.c3d'}: not a C3D file")
    assert rows["broken"]["frames"] == "" and rows["broken"]["nis_mean"] == "" and rows["broken"]["rms_m1"] == ""
    assert [rows[t]["status"] for t in ("t0", "t1", "t2")] == ["ok"] * 3
    assert "[1/4] broken: failed: " in captured.out
    assert not (out / "broken.csv").exists() and (out / "t2.csv").exists()


def test_calibrate_on_writes_one_calibration_that_every_trial_uses(tmp_path, trials, capsys):
    static = _record(tmp_path / "static.c3d", seconds=1.0, seed=7)
    out = tmp_path / "out"
    argv = ["--config", FINGER, "--markers", str(trials / "t*.c3d"), "--out-dir", str(out), "--calibrate", "--calibrate-on", str(static)]
    assert main(["batch", *argv, "--frames", "20"]) == 0
    assert f"calibration on static.c3d: ok -> {out / 'calibration.yaml'}" in capsys.readouterr().out
    trial_files = [f"t{k}.{ext}" for k in range(3) for ext in ("csv", "log")]
    assert sorted(p.name for p in out.iterdir()) == ["calibration.yaml", "summary.csv", *trial_files]
    alone = tmp_path / "calib.yaml"
    assert main(["calibrate", "--config", FINGER, "--markers", str(static), "--frames", "20", "--out", str(alone)]) == 0
    _same_calibration(out / "calibration.yaml", alone)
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
    rows = {row["trial"]: row for row in _summary(out)}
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
        _same_calibration(out / f"{name}.calib.yaml", alone)
        reference = tmp_path / f"{name}.csv"
        calibrated = str(out / f"{name}.calib.yaml")
        assert main(["track", "--config", calibrated, "--markers", str(trials / f"{name}.c3d"), "--out", str(reference)]) == 0
        assert (out / f"{name}.csv").read_bytes() == reference.read_bytes()


def _manifest_files(tmp_path: Path) -> Path:
    """Two subjects: s1 (the finger, one static recording for both of its trials), s2 (the chain, its own config)."""
    folder = tmp_path / "study"
    _record(folder / "s1" / "static.c3d", seconds=1.0, seed=5)
    _record(folder / "s1" / "reach.c3d", seed=1)
    _record(folder / "s1" / "grasp.c3d", seed=2)
    _record(folder / "s2" / "reach.c3d", config=CHAIN, seed=3)
    (folder / "s2" / "model.yaml").write_text(CHAIN.read_text().replace("urdf: chain.urdf", f"urdf: {CHAIN.parent / 'chain.urdf'}"))
    return folder


def test_a_manifest_in_csv_or_yaml_names_trials_models_and_calibrations(tmp_path):
    folder = _manifest_files(tmp_path)
    (folder / "trials.csv").write_text(
        "# two subjects\ntrial,markers,config,calibrate_on\n"
        "s1_reach,s1/reach.c3d,,s1/static.c3d\ns1_grasp,s1/grasp.c3d,,s1/static.c3d\n\ns2_reach,s2/reach.c3d,s2/model.yaml,\n"
    )
    (folder / "trials.yaml").write_text(
        "trials:\n"
        "  - {trial: s1_reach, markers: s1/reach.c3d, calibrate_on: s1/static.c3d}\n"
        "  - {trial: s1_grasp, markers: s1/grasp.c3d, calibrate_on: s1/static.c3d}\n"
        "  - {trial: s2_reach, markers: s2/reach.c3d, config: s2/model.yaml}\n"
    )
    for kind in ("csv", "yaml"):
        out = tmp_path / f"out_{kind}"
        manifest = str(folder / f"trials.{kind}")
        assert main(["batch", "--config", FINGER, "--manifest", manifest, "--out-dir", str(out), "--frames", "20"]) == 0
        rows = _summary(out)
        assert [r["trial"] for r in rows] == ["s1_reach", "s1_grasp", "s2_reach"] and {r["status"] for r in rows} == {"ok"}
        finger, chain = MarkerModel.from_yaml(INDEX_FINGER).marker_names, MarkerModel.from_yaml(CHAIN).marker_names
        assert list(rows[0])[6:] == [f"rms_{m}" for m in dict.fromkeys(finger + chain)]
        assert rows[2][f"rms_{finger[0]}"] == "" and rows[0][f"rms_{chain[0]}"] == "" and rows[0][f"rms_{finger[0]}"] != ""
        # one solve for s1's two trials, a copy each; s2 uncalibrated
        assert sorted(p.name for p in out.glob("*.yaml")) == ["s1_grasp.calib.yaml", "s1_reach.calib.yaml"]
        assert (out / "s1_grasp.calib.yaml").read_text() == (out / "s1_reach.calib.yaml").read_text()
    assert _timeless(_summary(tmp_path / "out_csv")) == _timeless(_summary(tmp_path / "out_yaml"))
    assert (tmp_path / "out_csv" / "s2_reach.csv").read_bytes() == (tmp_path / "out_yaml" / "s2_reach.csv").read_bytes()


@pytest.mark.parametrize(
    "text, message",
    [
        ("trial,markers,calibrate\nt,s1/reach.c3d,\n", "trials.csv, row 1, 'calibrate': unknown field; did you mean 'calibrate_on'?"),
        ("trial,file\nt,s1/reach.c3d\n", "trials.csv, row 1: the header ['trial', 'file'] has no 'markers' column"),
        ("trial,markers\nt,\n", "trials.csv, row 2, markers: blank; give the trial's marker file"),
        ("trial,markers\n# a comment\nt,s1/missing.c3d\n", "trials.csv, row 3, markers: no such file "),
        ("trial,markers\nt,s1/reach.c3d\nt,s1/grasp.c3d\n", "trials.csv, row 3, trial: 't' is also row 2's"),
        ("trial,markers\na/b,s1/reach.c3d\n", "trials.csv, row 2, trial: 'a/b' is not a file name"),
        ("markers,config\ns1/reach.c3d,s1/static.c3d\n", "trials.csv, row 2, config: "),  # a binary file
        ("markers\ns1/reach.c3d,extra\n", "trials.csv, row 2: 2 cells for the header's 1 columns"),
    ],
    ids=["unknown", "no-markers-column", "blank", "missing", "duplicate", "name", "config", "cells"],
)
def test_manifest_errors_name_the_file_the_row_and_the_field(tmp_path, capsys, text, message):
    folder = _manifest_files(tmp_path)
    (folder / "trials.csv").write_text(text)
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--manifest", str(folder / "trials.csv"), "--out-dir", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


@pytest.mark.parametrize(
    "text, config, message",
    [
        ("trials:\n  - {trial: t, marker: s1/reach.c3d}\n", FINGER, "trials.yaml, row 1, 'marker': unknown field; did you mean 'markers'?"),
        ("- {markers: s1/reach.c3d}\n- {markers: s2/reach.c3d, config: s2/model.yaml}\n", None,
         "trials.yaml, row 1, config: blank and no --config given"),
        ("trials: {markers: s1/reach.c3d}\n", FINGER, "trials.yaml: give a list of trials"),
        ("trials: [\n", FINGER, "trials.yaml: not valid YAML"),
    ],
    ids=["unknown", "no-config", "not-a-list", "syntax"],
)
def test_yaml_manifest_errors(tmp_path, capsys, text, config, message):
    folder = _manifest_files(tmp_path)
    (folder / "trials.yaml").write_text(text)
    out = tmp_path / "out"
    assert main(["batch", *(["--config", config] if config else []), "--manifest", str(folder / "trials.yaml"), "--out-dir", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_results_are_identical_in_process_on_loky_and_on_a_dask_cluster(tmp_path):
    """Three chain trials, the first calibrated on itself with every frame (the whole-recording fit forks where it may)."""
    pytest.importorskip("distributed")
    files = [str(_record(tmp_path / f"c{seed}.csv", config=CHAIN, seconds=1.0, rate=200.0, seed=seed)) for seed in range(3)]
    trials = [Trial("c0", files[0], str(CHAIN), calibrate_on=files[0])] + [Trial(f"c{k}", files[k], str(CHAIN)) for k in (1, 2)]
    runs = {"serial": (1, "loky"), "loky": (2, "loky"), "dask": (2, "dask")}
    for name, (jobs, backend) in runs.items():
        results = run_batch(trials, tmp_path / name, Options(), jobs=jobs, backend=backend)
        assert [r.status for r in results] == ["ok"] * 3, results
    for name in ("loky", "dask"):
        assert _timeless(_summary(tmp_path / name)) == _timeless(_summary(tmp_path / "serial"))
        for trial in trials:
            assert (tmp_path / name / f"{trial.name}.csv").read_bytes() == (tmp_path / "serial" / f"{trial.name}.csv").read_bytes()
        _same_calibration(tmp_path / name / "c0.calib.yaml", tmp_path / "serial" / "c0.calib.yaml")


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--markers", "{data}/*.trc"], "--markers: no file matches"),
        (["--markers", "{data}/*.c3d", "--jobs", "0"], "--jobs: '0' is not a process count"),
        (["--markers", "{data}/*.c3d", "--jobs", "many"], "--jobs: 'many' is not a process count"),
        (["--markers", "{data}/*.c3d", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --backend dask"),
        (["--markers", "{data}/*.c3d", "--frames", "20"], "--frames and --robust tune the calibration: give --calibrate too"),
        (["--markers", "{data}/*.c3d", "--calibrate-on", "{data}/absent.c3d"], "--calibrate-on: no such file"),
        (["--markers", "{data}/*.c3d", "{data}/again/t0.c3d"], "trial 't0': both "),
        (["--markers", "{data}/*.c3d", "--output-hz", "-1"], "--output-hz: -1.0 is not a positive rate"),
    ],
    ids=["no-match", "jobs-0", "jobs-word", "scheduler", "frames", "calibrate-on", "same-stem", "rate"],
)
def test_bad_arguments_exit_2_in_one_line_before_any_work(tmp_path, trials, capsys, flags, message):
    _record(trials / "again" / "t0.c3d", seed=9)
    out = tmp_path / "out"
    argv = ["batch", "--config", FINGER, "--out-dir", str(out), *(f.format(data=trials) for f in flags)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not out.exists()


def test_an_out_dir_that_cannot_be_made_and_a_missing_dask_exit_2(tmp_path, trials, capsys, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(blocker / "out")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out), "--backend", "dask"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --backend dask needs dask.distributed: pip install 'artic-est[cluster]'"]
    assert not out.exists()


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
        _record(data / name, seed=len(name))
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


def test_sigint_exits_130_and_leaves_no_partial_file(tmp_path):
    for seed in range(8):
        _record(tmp_path / "data" / f"long{seed}.c3d", seconds=1.5, rate=480.0, seed=seed)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "artic_est.cli", "batch", "--config", FINGER, "--markers", str(tmp_path / "data" / "*.c3d"),
            "--out-dir", str(out), "--jobs", "2"]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        first = process.stdout.readline()  # one trial done, the next ones under way
        interrupted = time.perf_counter()
        assert first.startswith("[1/8] "), first
        time.sleep(0.2)
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=30)
    finally:
        process.kill()
    assert process.returncode == 130 and err.strip().splitlines()[-1] == "interrupted", err
    assert time.perf_counter() - interrupted < 10  # the workers stopped, not waited for
    names = sorted(p.name for p in out.iterdir())
    assert "summary.csv" not in names and not [n for n in names if n.startswith(".")], names
    for name in names:  # what a finished trial wrote is whole
        lines = (out / name).read_text().splitlines()
        assert lines[-1].startswith('result: {"status": "ok"') if name.endswith(".log") else len(lines) == 1.5 * 480 + 1, name
    finished = {name.removesuffix(".log") for name in names if name.endswith(".log")}
    made = _mtimes(out)
    assert main(argv[3:]) == 0  # run again: what finished is kept, the rest done
    statuses = _statuses(out)
    assert {name for name, status in statuses.items() if status == "ok (up to date)"} == finished and len(statuses) == 8
    assert all(_mtimes(out)[f"{name}.{ext}"] == made[f"{name}.{ext}"] for name in finished for ext in ("csv", "log"))


def test_plots_a_page_per_ok_trial_and_none_for_a_failed_one(tmp_path, trials, capsys):
    import matplotlib.image

    from artic_est.plots import DPI, FIG_WIDTH_IN, HEADER_IN, ROW_HEIGHT_IN

    (trials / "broken.c3d").write_bytes(b"not a c3d at all")
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out), "--plots"]) == 1
    assert sorted(p.name for p in out.glob("*.png")) == ["t0.png", "t1.png", "t2.png"]
    rows = len(MarkerModel.from_yaml(INDEX_FINGER).joint_names) + 2  # a panel per joint, markers used, residual per marker
    for name in ("t0", "t1", "t2"):
        path = out / f"{name}.png"
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
        image = matplotlib.image.imread(path)
        assert image.shape[:2] == (round((HEADER_IN + ROW_HEIGHT_IN * rows) * DPI), round(FIG_WIDTH_IN * DPI)), image.shape
        assert image[..., :3].std() > 0.05  # something is drawn
        assert f"wrote {path}" in (out / f"{name}.log").read_text()
    capsys.readouterr()
    svg = tmp_path / "svg"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "t0.c3d"), "--out-dir", str(svg), "--plots", "svg"]) == 0
    assert (svg / "t0.svg").read_text().startswith("<?xml") and not list(svg.glob("*.png"))


def test_a_log_per_trial_says_what_track_would_and_why_a_trial_failed(tmp_path, trials, monkeypatch):
    (trials / "broken.c3d").write_bytes(b"not a c3d at all")
    out = tmp_path / "out"
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out)]) == 1
    log = (out / "broken.log").read_text().splitlines()
    assert log[0] == "artic-est batch: trial broken" and log[1].startswith("settings: {")
    assert log[2] == f"== tracking {trials / 'broken.c3d'} on {os.path.abspath(FINGER)}"
    assert log[3].startswith(f"error: {trials / 'broken.c3d'}: not a C3D file") and log[4].startswith('result: {"status": "')
    log = (out / "t1.log").read_text().splitlines()
    assert log[3].startswith("jerk_psd x ") and log[4].startswith("360 rows, ") and "markers used on average" in log[4]
    assert log[-2] == f"wrote {out / 't1.csv'}" and log[-1].startswith('result: {"status": "ok", "frames": 360')
    # an unexpected error: its traceback too
    import artic_est.tracking.recording

    def broken(*args, **kwargs):
        raise ValueError("a bug")

    monkeypatch.setattr(artic_est.tracking.recording, "track_recording", broken)
    assert main(["batch", "--config", FINGER, "--markers", str(trials / "t0.c3d"), "--out-dir", str(tmp_path / "bug")]) == 1
    log = (tmp_path / "bug" / "t0.log").read_text()
    assert "error: ValueError: a bug\nTraceback (most recent call last):" in log and "in track_one" in log
    assert _statuses(tmp_path / "bug") == {"t0": "ValueError: a bug"}


def test_a_rerun_skips_what_is_up_to_date_redoes_what_changed_and_force_redoes_all(tmp_path, trials, capsys):
    out = tmp_path / "out"
    argv = ["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out), "--calibrate", "--frames", "20",
            "--plots"]
    assert main(argv) == 0
    first, made = _summary(out), _mtimes(out)
    assert len(made) == 3 * 4  # angles, calibration, figure, log
    capsys.readouterr()
    assert main(argv) == 0  # nothing to do: every row read back from its log, no file touched
    printed = capsys.readouterr().out.splitlines()
    assert printed == [f"[{k + 1}/3] t{k}: ok (up to date), 360 frames" + printed[k].split("360 frames")[1] for k in range(3)] + [
        f"3 trials ok (3 up to date) -> {out / 'summary.csv'}"]
    assert _mtimes(out) == made
    assert _summary(out) == [{**row, "status": "ok (up to date)"} for row in first]
    os.utime(trials / "t1.c3d")  # t1's markers changed: t1 alone redone, calibration included
    assert main(argv) == 0
    assert _statuses(out) == {"t0": "ok (up to date)", "t1": "ok", "t2": "ok (up to date)"}
    now = _mtimes(out)
    assert {name for name in made if now[name] != made[name]} == {"t1.csv", "t1.calib.yaml", "t1.png", "t1.log"}
    assert _timeless(_summary(out))[1] == _timeless(first)[1]
    assert main([*argv, "--force"]) == 0
    assert set(_statuses(out).values()) == {"ok"} and all(_mtimes(out)[name] != now[name] for name in now)
    assert _timeless(_summary(out)) == _timeless(first)
    (out / "t2.png").unlink()  # an output gone: that trial redone
    assert main(argv) == 0
    assert _statuses(out) == {"t0": "ok (up to date)", "t1": "ok (up to date)", "t2": "ok"}
    assert main([*argv, "--degrees"]) == 0  # a flag that shapes the outputs: every trial redone
    assert set(_statuses(out).values()) == {"ok"}


def test_a_rerun_keeps_a_shared_calibration_that_is_up_to_date(tmp_path, trials, capsys):
    static = _record(tmp_path / "static.c3d", seconds=1.0, seed=7)
    out = tmp_path / "out"
    argv = ["batch", "--config", FINGER, "--markers", str(trials / "*.c3d"), "--out-dir", str(out), "--calibrate-on", str(static),
            "--frames", "20"]
    assert main(argv) == 0
    made = _mtimes(out)
    os.utime(trials / "t0.c3d")
    capsys.readouterr()
    assert main(argv) == 0
    assert "calibration on" not in capsys.readouterr().out  # not solved again
    assert _statuses(out) == {"t0": "ok", "t1": "ok (up to date)", "t2": "ok (up to date)"}
    now = _mtimes(out)
    assert {name for name in made if now[name] != made[name]} == {"t0.csv", "t0.log"}
    log = (out / "t0.log").read_text()
    assert "(kept: up to date since an earlier run)\nparameter " in log and f"wrote {out / 'calibration.yaml'}" in log
    os.utime(static)  # the calibration's recording changed: solved again, every trial redone on it
    assert main(argv) == 0
    assert f"calibration on static.c3d: ok -> {out / 'calibration.yaml'}" in capsys.readouterr().out
    assert set(_statuses(out).values()) == {"ok"} and all(_mtimes(out)[name] != now[name] for name in now)


def test_the_progress_bar_counts_trials_on_a_terminal_only():
    import io

    from artic_est.batch.report import ProgressBar, TrialResult

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    terminal = Terminal()
    with ProgressBar(2, stream=terminal) as bar:
        bar.trial(TrialResult("a", "ok", 1.0, 10, 1.0, 7.0))
        bar.line("[1/2] a: ok")
        bar.trial(TrialResult("b", "why", 1.0))
    drawn = terminal.getvalue()
    assert "[" + "#" * 12 + "." * 12 + "] 1/2 trials, 1 ok, 0 failed, 0:00 elapsed" in drawn
    assert "2/2 trials, 1 ok, 1 failed" in drawn and drawn.endswith("\r\x1b[K")  # cleared at the end
    quiet = io.StringIO()
    with ProgressBar(2, stream=quiet) as bar:
        bar.trial(TrialResult("a", "ok", 1.0))
    assert quiet.getvalue() == ""


def test_help_loads_no_heavy_module():
    code = ("import contextlib, io, json, sys\nfrom artic_est.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n    main(['batch', '--help'])\n"
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'pinocchio', 'numba', 'joblib', 'distributed'})))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stderr
