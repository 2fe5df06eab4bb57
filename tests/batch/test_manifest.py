"""The trial list from a manifest (CSV or YAML: trials, models, calibrations per row); its errors name the file, row and field."""

from __future__ import annotations

from pathlib import Path

import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main

from batch_trials import FINGER, record, summary, timeless
from conftest import CHAIN, INDEX_FINGER


def _manifest_files(tmp_path: Path) -> Path:
    """Two subjects: s1 (the finger, one static recording for both of its trials), s2 (the chain, its own config)."""
    folder = tmp_path / "study"
    record(folder / "s1" / "static.c3d", seconds=1.0, seed=5)
    record(folder / "s1" / "reach.c3d", seed=1)
    record(folder / "s1" / "grasp.c3d", seed=2)
    record(folder / "s2" / "reach.c3d", config=CHAIN, seed=3)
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
        rows = summary(out)
        assert [r["trial"] for r in rows] == ["s1_reach", "s1_grasp", "s2_reach"] and {r["status"] for r in rows} == {"ok"}
        finger, chain = MarkerModel.from_yaml(INDEX_FINGER).marker_names, MarkerModel.from_yaml(CHAIN).marker_names
        assert list(rows[0])[6:] == [f"rms_{m}" for m in dict.fromkeys(finger + chain)]
        assert rows[2][f"rms_{finger[0]}"] == "" and rows[0][f"rms_{chain[0]}"] == "" and rows[0][f"rms_{finger[0]}"] != ""
        # one solve for s1's two trials, a copy each; s2 uncalibrated
        assert sorted(p.name for p in out.glob("*.yaml")) == ["s1_grasp.calib.yaml", "s1_reach.calib.yaml"]
        assert (out / "s1_grasp.calib.yaml").read_text() == (out / "s1_reach.calib.yaml").read_text()
    assert timeless(summary(tmp_path / "out_csv")) == timeless(summary(tmp_path / "out_yaml"))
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
