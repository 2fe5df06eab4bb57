"""`artic-est batch`'s flags: bad ones refused in one line before any work (exit 2), --help without the heavy modules."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from artic_est.cli import main

from batch_trials import FINGER, record, record_trials


@pytest.fixture
def trials(tmp_path) -> Path:
    """Three short finger recordings, data/t0.c3d .. t2.c3d."""
    return record_trials(tmp_path)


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
    record(trials / "again" / "t0.c3d", seed=9)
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


def test_help_loads_no_heavy_module():
    code = ("import contextlib, io, json, sys\nfrom artic_est.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n    main(['batch', '--help'])\n"
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'pinocchio', 'numba', 'joblib', 'distributed'})))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stderr
