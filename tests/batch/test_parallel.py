"""The workers: the same results in process, on loky and on a dask cluster; SIGINT stops them and leaves no partial file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from artic_est.batch.manifest import Trial
from artic_est.batch.plan import Options, run_batch
from artic_est.cli import main

from batch_trials import FINGER, mtimes, record, same_calibration, statuses, summary, timeless
from conftest import CHAIN


def test_results_are_identical_in_process_on_loky_and_on_a_dask_cluster(tmp_path):
    """Three chain trials, the first calibrated on itself with every frame (the whole-recording fit forks where it may)."""
    pytest.importorskip("distributed")
    files = [str(record(tmp_path / f"c{seed}.csv", config=CHAIN, seconds=1.0, rate=200.0, seed=seed)) for seed in range(3)]
    trials = [Trial("c0", files[0], str(CHAIN), calibrate_on=files[0])] + [Trial(f"c{k}", files[k], str(CHAIN)) for k in (1, 2)]
    runs = {"serial": (1, "loky"), "loky": (2, "loky"), "dask": (2, "dask")}
    for name, (jobs, backend) in runs.items():
        results = run_batch(trials, tmp_path / name, Options(), jobs=jobs, backend=backend)
        assert [r.status for r in results] == ["ok"] * 3, results
    for name in ("loky", "dask"):
        assert timeless(summary(tmp_path / name)) == timeless(summary(tmp_path / "serial"))
        for trial in trials:
            assert (tmp_path / name / f"{trial.name}.csv").read_bytes() == (tmp_path / "serial" / f"{trial.name}.csv").read_bytes()
        same_calibration(tmp_path / name / "c0.calib.yaml", tmp_path / "serial" / "c0.calib.yaml")


def test_sigint_exits_130_and_leaves_no_partial_file(tmp_path):
    for seed in range(8):
        record(tmp_path / "data" / f"long{seed}.c3d", seconds=1.5, rate=480.0, seed=seed)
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
    made = mtimes(out)
    assert main(argv[3:]) == 0  # run again: what finished is kept, the rest done
    by_trial = statuses(out)
    assert {name for name, status in by_trial.items() if status == "ok (up to date)"} == finished and len(by_trial) == 8
    assert all(mtimes(out)[f"{name}.{ext}"] == made[f"{name}.{ext}"] for name in finished for ext in ("csv", "log"))


@pytest.mark.parametrize("jobs", [1, 2], ids=["in-process", "loky"])
def test_workers_map_yields_every_tasks_index_and_result(jobs):
    from artic_est.batch.parallel import Workers

    tasks = list(range(7))
    with Workers(jobs, "loky", None) as workers:
        results = list(workers.map(pow, tasks, 3))  # pow(task, 3): a function any process can import
        assert list(workers.map(pow, [], 3)) == []
        with pytest.raises(ZeroDivisionError):  # a task's error reaches the caller
            list(workers.map(divmod, [1, 2], 0))
    assert sorted(results) == [(i, i**3) for i in tasks]
    if jobs == 1:
        assert results == [(i, i**3) for i in tasks]  # in process: in order


def test_leaving_the_workers_closes_a_map_still_running():
    from artic_est.batch.parallel import Workers

    with Workers(1, "loky", None) as workers:
        running = workers.map(pow, [1, 2, 3], 2)
        assert next(running) == (0, 1)
    assert workers.running == [] and list(running) == []  # closed: the rest never run
