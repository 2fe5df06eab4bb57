"""`artic-est export`: --clamped passed on, its refusals in one line before any work (the .osim: tests/files/test_osim_export.py)."""

from __future__ import annotations

import sys

import pytest

from artic_est.cli import main

from conftest import CHAIN


@pytest.mark.parametrize("clamped", [False, True], ids=["ranges", "clamped"])
def test_export_writes_the_model_and_passes_clamped_on(tmp_path, capsys, opensim, clamped: bool) -> None:
    out = tmp_path / "chain.osim"
    assert main(["export", "--config", str(CHAIN), "--osim", str(out), *(["--clamped"] if clamped else [])]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {out} (")
    osim_model = opensim.Model(str(out))  # kept: its sets die with it
    coordinates = osim_model.getCoordinateSet()
    assert coordinates.get("j_rev").getDefaultClamped() == clamped and coordinates.get("j_pri").getDefaultClamped() == clamped


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), captured.err
    return lines[0]


@pytest.mark.parametrize("case", ["extension", "no_folder", "a_folder", "not_writable"])
def test_bad_osim_paths_are_refused_before_any_work(tmp_path, capsys, monkeypatch, case):
    target = {"extension": tmp_path / "model.xml", "no_folder": tmp_path / "missing" / "model.osim",
              "a_folder": tmp_path / "folder.osim", "not_writable": tmp_path / "model.osim"}[case]
    if case == "a_folder":
        target.mkdir()
    if case == "not_writable":  # root may write anywhere: the permission is what the check asks for
        monkeypatch.setattr("artic_est.files.osim_export.os.access", lambda path, mode: False)
    # the config does not exist: an error about it would mean the model was read before the path was checked
    assert main(["export", "--config", str(tmp_path / "absent.yaml"), "--osim", str(target)]) == 2
    line = one_error_line(capsys)
    assert "absent.yaml" not in line and str(target) in line
    assert {"extension": ".osim", "no_folder": "does not exist", "a_folder": "folder", "not_writable": "not writable"}[case] in line
    assert sorted(p.name for p in tmp_path.iterdir()) == (["folder.osim"] if case == "a_folder" else [])


def test_missing_opensim_is_one_line_naming_pip_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "opensim", None)  # `import opensim` raises ImportError
    assert main(["export", "--plugin", "index_finger", "--osim", str(tmp_path / "model.osim")]) == 2
    assert "pip install opensim" in one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_a_name_opensim_refuses_is_one_line_naming_it(tmp_path, capsys, opensim):
    config = tmp_path / "odd.yaml"
    markers = "  'tip/1': {link: c, offset: [0.01, 0, 0]}\n  r1: {}\n  a1: {}\n"
    config.write_text(f"urdf: {CHAIN.parent / 'chain.urdf'}\nmarkers:\n{markers}")
    assert main(["export", "--config", str(config), "--osim", str(tmp_path / "odd.osim")]) == 2
    line = one_error_line(capsys)
    assert "marker 'tip/1'" in line and "rename" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["odd.yaml"]
