"""`artic-est plot`: a figure of an angles file (with its truth) in PNG or PDF, and its errors in one line writing nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from artic_est.cli import main
from artic_est.plots import read_angles

from conftest import INDEX_FINGER
from figures import N_JOINTS, check_png, expected_size, simulated_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A 1 s simulated recording (with its truth beside it) of the index finger."""
    return simulated_recording(tmp_path_factory.mktemp("recording"))


@pytest.mark.timeout(60)
def test_plot_command_from_an_angles_csv(recording: Path, tmp_path: Path, capsys) -> None:
    angles = tmp_path / "angles.csv"
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(recording), "--out", str(angles), "--degrees"]) == 0
    table = read_angles(angles)
    assert table.degrees and table.joints == ("mcp_abd", "mcp_flex", "pip_flex", "dip_flex")
    plain, with_truth, pdf = tmp_path / "plain.png", tmp_path / "truth.png", tmp_path / "fig.pdf"
    assert main(["plot", str(angles), "--out", str(plain)]) == 0
    check_png(plain, N_JOINTS + 1)
    truth = recording.with_name("trial.truth.npz")
    assert main(["plot", str(angles), "--out", str(with_truth), "--truth", str(truth), "--config", str(INDEX_FINGER)]) == 0
    check_png(with_truth, N_JOINTS + 2)
    assert main(["plot", str(angles), "--out", str(pdf)]) == 0
    assert pdf.read_bytes()[:5] == b"%PDF-"
    width, height = expected_size(N_JOINTS + 1)
    assert f"wrote {plain} ({width} x {height} px)" in capsys.readouterr().out


def test_plot_errors_are_one_line_and_write_nothing(recording: Path, tmp_path: Path, capsys) -> None:
    angles = tmp_path / "angles.csv"
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(recording), "--out", str(angles)]) == 0
    capsys.readouterr()
    truth = str(recording.with_name("trial.truth.npz"))
    assert main(["plot", str(angles), "--out", str(tmp_path / "fig.jpg")]) == 2
    assert main(["plot", str(angles), "--out", str(tmp_path / "fig.png"), "--truth", truth]) == 2  # no model given
    assert main(["plot", str(recording), "--out", str(tmp_path / "fig.png")]) == 2  # not an angles file
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 3 and all(line.startswith("error: ") for line in errors)
    assert "--truth: give the model" in errors[1]
    assert not list(tmp_path.glob("fig*")) and not list(tmp_path.glob(".*"))
