"""Figures: track --plot, the plot command and the calibration bars write valid images of the expected size."""

from __future__ import annotations

import struct
from pathlib import Path

import matplotlib.image
import pytest
import yaml

from artic_est.cli import main
from artic_est.errors import ArticError
from artic_est.plots import DPI, FIG_WIDTH_IN, HEADER_IN, ROW_HEIGHT_IN, read_angles

from conftest import INDEX_FINGER

N_JOINTS = 4  # the index finger


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's signature and IHDR chunk; fails on anything that is not a PNG."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def expected_size(rows: int) -> tuple[int, int]:
    return round(FIG_WIDTH_IN * DPI), round((HEADER_IN + ROW_HEIGHT_IN * rows) * DPI)


def check_png(path: Path, rows: int) -> None:
    assert png_size(path) == expected_size(rows)
    image = matplotlib.image.imread(path)
    assert image.shape[:2] == expected_size(rows)[::-1]
    assert image[..., :3].std() > 0.05  # something is drawn


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A 1 s simulated recording (with its truth beside it) of the index finger."""
    folder = tmp_path_factory.mktemp("recording")
    markers = folder / "trial.npz"
    assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "1", "--occlusion", "0.1", "--out", str(markers)]) == 0
    return markers


@pytest.mark.timeout(60)
def test_track_plot_writes_angles_error_and_covariance_panels(recording: Path, tmp_path: Path) -> None:
    figure = tmp_path / "fig.png"
    code = main(["track", "--config", str(INDEX_FINGER), "--markers", str(recording), "--out", str(tmp_path / "a.csv"),
                 "--plot", str(figure)])  # fmt: skip
    assert code == 0
    check_png(figure, N_JOINTS + 2)  # joints, error (truth beside the markers), covariance norm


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


def _calibrated_yaml(folder: Path) -> Path:
    """A calibrated YAML as calibrate writes it (DESIGN.md "Results out"), built by hand."""
    config = yaml.safe_load(INDEX_FINGER.read_text())
    config["urdf"] = str((INDEX_FINGER.parent / config["urdf"]).resolve())
    config["base"]["prior"] = {"xyz": [0.001, -0.002, 0.003], "rpy": [0.01, -0.02, 0.03],
                               "std_xyz": [0.001, 0.002, 0.0015], "std_rot": [0.01, 0.02, 0.3]}  # fmt: skip
    for k, segment in enumerate(config["segments"]):
        segment.update(init=segment["init"] + 0.001 * k, std=0.002 + 0.001 * k)
    for k, marker in enumerate(config["markers"].values()):
        marker["std"] = 0.0005 * (k + 1)
    names = list(config["markers"])
    config["calibration"] = {"frames": list(range(20)), "rms_m": {n: 0.002 + 0.0001 * k for k, n in enumerate(names)},
                             "cost": 12.5, "solver_s": 1.2, "unidentified": []}  # fmt: skip
    path = folder / "calib.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


@pytest.mark.timeout(60)
def test_calibration_bars_from_a_calibrated_yaml(tmp_path: Path) -> None:
    figure = tmp_path / "fig3.png"
    assert main(["plot", str(_calibrated_yaml(tmp_path)), "--out", str(figure)]) == 0
    check_png(figure, 4)  # base position | orientation, segments, marker offsets, RMS


@pytest.mark.timeout(120)
def test_calibrate_plot_draws_the_calibrated_yaml(recording: Path, tmp_path: Path) -> None:
    out, figure = tmp_path / "calib.yaml", tmp_path / "fig3.png"
    code = main(["calibrate", "--config", str(INDEX_FINGER), "--markers", str(recording), "--frames", "10",
                 "--out", str(out), "--plot", str(figure)])  # fmt: skip
    assert code == 0 and out.is_file()
    check_png(figure, 4)


def test_read_angles_refuses_a_file_without_joint_columns(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    path.write_text("time,a,b\n0,1,2\n")
    with pytest.raises(ArticError, match="no '<joint>, <joint>_std' column pair"):
        read_angles(path)
