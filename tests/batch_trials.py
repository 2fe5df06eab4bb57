"""What the tests of `artic-est batch` share (tests/batch, tests/cli/test_cli_batch.py): short finger recordings,
the summary CSV read back, the outputs' modification times, two calibrated YAMLs compared."""

from __future__ import annotations

import csv
from pathlib import Path

from artic_est.body.model import MarkerModel
from artic_est.sources import simulate, write_markers

from conftest import INDEX_FINGER

NOISE_M = 0.003
FINGER = str(INDEX_FINGER)


def record(path: Path, config=INDEX_FINGER, seconds: float = 1.5, rate: float = 240.0, seed: int = 0, **changes) -> Path:
    """A simulated recording of the model written to `path` (its folder made): noise NOISE_M [m], 10 % occlusion."""
    model = MarkerModel.from_yaml(config)
    data, _ = simulate(model, seconds=seconds, rate=rate, noise=NOISE_M, occlusion=0.1, seed=seed, **changes)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_markers(path, data)
    return path


def record_trials(folder: Path) -> Path:
    """Three short finger recordings, folder/data/t0.c3d .. t2.c3d: returns folder/data."""
    for seed in range(3):
        record(folder / "data" / f"t{seed}.c3d", seed=seed)
    return folder / "data"


def summary(folder: Path) -> list[dict[str, str]]:
    """The rows of folder/summary.csv."""
    with open(folder / "summary.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def mtimes(folder: Path) -> dict[str, int]:
    """Each output's modification time [ns] but the summary's."""
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir() if p.name != "summary.csv"}


def statuses(folder: Path) -> dict[str, str]:
    """The summary's status per trial."""
    return {row["trial"]: row["status"] for row in summary(folder)}


def timeless(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """Summary rows without their wall time."""
    return [{k: v for k, v in row.items() if k != "seconds"} for row in rows]


def same_calibration(a: Path, b: Path) -> None:
    """Two calibrated YAMLs equal but for the solver's wall time and the urdf path (relative to each file)."""

    def keep(path: Path) -> list[str]:
        return [line for line in path.read_text().splitlines() if not line.lstrip().startswith(("solver_s:", "urdf:"))]

    assert keep(a) == keep(b)
