"""`artic-est simulate`: the library's recording and its truth written beside it (never one without the other), the stream flags refused."""

from __future__ import annotations

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import ArticError
from artic_est.sources.files import read_markers
from artic_est.sources.sim import read_truth, simulate, truth_path

from conftest import INDEX_FINGER, assert_close


def test_simulate_writes_the_librarys_recording_with_its_truth_beside_it(tmp_path, capsys) -> None:
    out = tmp_path / "trial.npz"
    argv = ["--seconds", "0.5", "--rate", "100", "--occlusion", "0.2", "--outliers", "0.05", "--seed", "4", "--out", str(out)]
    assert main(["simulate", "--config", str(INDEX_FINGER), *argv]) == 0
    data, truth = simulate(MarkerModel.from_yaml(INDEX_FINGER), seconds=0.5, rate=100.0, occlusion=0.2, outliers=0.05, seed=4)
    written, written_truth = read_markers(out), read_truth(truth_path(out))
    assert written.labels == data.labels and written.rate == data.rate
    assert_close(written.times, data.times, atol=0.0)
    assert np.array_equal(np.isnan(written.markers), np.isnan(data.markers)) and np.isnan(data.markers).any()
    seen = ~np.isnan(data.markers)
    assert_close(written.markers[seen], data.markers[seen], atol=0.0)
    assert_close(written_truth.q, truth.q, atol=0.0)
    assert np.array_equal(written_truth.outliers, truth.outliers) and truth.outliers.any()
    printed = capsys.readouterr().out
    assert f"simulated {len(data)} frames x 7 markers at 100 Hz: {100 * truth.occlusion_ratio:.1f} % hidden" in printed
    assert f"-> {out}, {truth_path(out)}" in printed


def test_markers_are_not_left_without_their_truth(tmp_path, capsys, monkeypatch) -> None:
    def refuse(path, truth) -> None:
        raise ArticError(f"{path}: the disk is full")

    monkeypatch.setattr("artic_est.sources.sim.write_truth", refuse)
    out = tmp_path / "trial.csv"
    assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.2", "--out", str(out)]) == 2
    assert "the disk is full" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_udp_injections_on_another_stream_are_refused(capsys) -> None:
    assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.1", "--stream", "qtm://127.0.0.1:0", "--loss", "0.1"]) == 2
    assert "give --stream udp://HOST:PORT or leave them out" in capsys.readouterr().err
