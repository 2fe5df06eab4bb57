"""Figures: track --plot, calibrate --plot and the calibration bars write valid images of the expected size; read_angles refuses a
file without joints (the plot command: tests/cli/test_plot.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from artic_est.cli import main
from artic_est.errors import ArticError
from artic_est.plots import read_angles

from conftest import INDEX_FINGER
from figures import N_JOINTS, check_png, simulated_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A 1 s simulated recording (with its truth beside it) of the index finger."""
    return simulated_recording(tmp_path_factory.mktemp("recording"))


@pytest.mark.timeout(60)
def test_track_plot_writes_angles_error_and_covariance_panels(recording: Path, tmp_path: Path) -> None:
    figure = tmp_path / "fig.png"
    code = main(["track", "--config", str(INDEX_FINGER), "--markers", str(recording), "--out", str(tmp_path / "a.csv"),
                 "--plot", str(figure)])  # fmt: skip
    assert code == 0
    check_png(figure, N_JOINTS + 2)  # joints, error (truth beside the markers), covariance norm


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
