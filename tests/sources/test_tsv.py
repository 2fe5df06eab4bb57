"""Qualisys TSV exports (sources/tsv.py): a real excerpt, the old layout without frame and time columns, the row count."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.sources import read_markers

from conftest import ROOT

EXCERPT = ROOT / "tests" / "data" / "qualisys_glove_excerpt.tsv"

def test_qualisys_excerpt_reads_labels_rate_metres_and_gaps():
    data = read_markers(EXCERPT)
    assert len(data) == 200 and len(data.labels) == 21
    assert data.labels[:4] == ("hand_top", "hand_left", "hand_right", "thumb_tip")
    assert data.labels[-1] == "pillow_right"
    assert data.rate == 100.0
    assert data.times[0] == pytest.approx(7.99) and data.times[-1] == pytest.approx(9.98)
    first_row = EXCERPT.read_text().splitlines()[12].split("\t")
    assert first_row[0] == "800"
    np.testing.assert_allclose(data.markers[0, 0], [float(v) / 1000 for v in first_row[2:5]], rtol=0, atol=1e-12)
    gap_rows = np.flatnonzero(np.isnan(data.markers[:, 3, 0]))
    np.testing.assert_array_equal(gap_rows, np.arange(86, 108))  # frames 886-907
    others = np.delete(data.markers, 3, axis=1)
    assert not np.isnan(others).any()


def test_qualisys_tsv_without_frame_and_time_columns(tmp_path, capsys):
    path = tmp_path / "old.tsv"
    path.write_text(
        "NO_OF_FRAMES\t3\nFREQUENCY\t200\nNO_OF_MARKERS\t2\nMARKER_NAMES\ta\tb\n"
        "1.0\t2.0\t3.0\t4.0\t5.0\t6.0\n"
        "0.000\t0.000\t0.000\t4.5\t\t6.5\n"
        "1.2\t2.2\t3.2\tnan\tnan\tnan\n"
    )
    data = read_markers(path)
    assert data.labels == ("a", "b") and data.rate == 200.0
    np.testing.assert_allclose(data.times, [0.0, 0.005, 0.01])
    np.testing.assert_allclose(data.markers[0], [[0.001, 0.002, 0.003], [0.004, 0.005, 0.006]])
    np.testing.assert_array_equal(np.isnan(data.markers[:, :, 0]), [[False, False], [True, True], [False, True]])
    assert capsys.readouterr().err == ""


def test_more_rows_than_announced_are_read_with_a_warning(tmp_path, capsys):
    path = tmp_path / "long.tsv"
    path.write_text("NO_OF_FRAMES\t1\nFREQUENCY\t200\nNO_OF_MARKERS\t1\nMARKER_NAMES\ta\n1.0\t2.0\t3.0\n1.1\t2.1\t3.1\n")
    assert len(read_markers(path)) == 2
    assert "NO_OF_FRAMES is 1 but the file has 2 rows" in capsys.readouterr().err
