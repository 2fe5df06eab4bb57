"""What a batch reports: the summary CSV, a log per trial read back by a re-run, a one-page figure per ok trial, the progress bar."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main

from batch_trials import FINGER, record_trials, statuses, summary
from conftest import INDEX_FINGER


@pytest.fixture
def trials(tmp_path) -> Path:
    """Three short finger recordings, data/t0.c3d .. t2.c3d."""
    return record_trials(tmp_path)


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
    assert statuses(tmp_path / "bug") == {"t0": "ValueError: a bug"}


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


def test_the_summary_csv_has_a_row_per_trial_and_blanks_where_a_number_is_unknown(tmp_path):
    from artic_est.batch.report import TrialResult, write_summary

    results = [TrialResult("t0", "ok", 1.23456, 360, 1.0123456789, 6.5, {"m1": 0.0031234567, "m2": math.nan}),
               TrialResult("broken", "broken.c3d: not a C3D file", 0.01)]
    write_summary(tmp_path / "summary.csv", results, ["m1", "m2", "m3"])
    rows = summary(tmp_path)
    assert list(rows[0]) == ["trial", "status", "frames", "seconds", "nis_mean", "markers_used", "rms_m1", "rms_m2", "rms_m3"]
    assert rows[0] == {"trial": "t0", "status": "ok", "frames": "360", "seconds": "1.235", "nis_mean": "1.01235", "markers_used": "6.5",
                       "rms_m1": "0.00312346", "rms_m2": "", "rms_m3": ""}  # 6 significant digits; NaN or no marker: blank
    assert rows[1] == {"trial": "broken", "status": "broken.c3d: not a C3D file", "frames": "", "seconds": "0.010", "nis_mean": "",
                       "markers_used": "", "rms_m1": "", "rms_m2": "", "rms_m3": ""}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.csv"]  # no temporary left


def test_a_log_reads_back_its_settings_row_and_calibration_section(tmp_path):
    from artic_est.batch.report import KEPT, TrialResult, read_log, write_log

    printed = ("== tracking t0.c3d on m.yaml", "jerk_psd x 1.5")
    result = TrialResult("t0", "ok", 2.5, 360, 0.98, 6.9, {"m1": 0.003, "m2": math.nan}, log=printed)
    section = ("== calibration on static.c3d (m.yaml) -> calibration.yaml: ok (1.0 s)", "parameter  initial  calibrated",
               "copied to t0.calib.yaml")
    path = str(tmp_path / "t0.log")
    write_log(path, {"smooth": True, "markers": "t0.c3d"}, section, result)
    record = read_log(path, "t0")
    assert record is not None and record.settings == {"markers": "t0.c3d", "smooth": True}
    assert record.result.to_json() == result.to_json() and record.result.trial == "t0"
    assert record.result.rms_m["m1"] == 0.003 and math.isnan(record.result.rms_m["m2"])  # NaN written as null, read back as NaN
    assert record.calibration == section
    assert record.kept() == (section[0], KEPT, section[1])  # for another trial: marked kept, without the copy line
    text = (tmp_path / "t0.log").read_text()
    (tmp_path / "cut.log").write_text(text[: text.rindex("result: ")])  # a log cut short: not a record
    assert read_log(str(tmp_path / "cut.log"), "t0") is None and read_log(str(tmp_path / "absent.log"), "t0") is None
