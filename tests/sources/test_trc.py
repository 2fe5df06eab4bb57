"""TRC files (sources/trc.py): what OpenSim-style exports hold (blank lines, empty cells, short rows)."""

from __future__ import annotations

import numpy as np

from artic_est.sources import read_markers

from recordings import trc_text


def test_trc_with_blank_line_empty_cell_and_short_row(tmp_path):
    path = tmp_path / "x.trc"
    path.write_text(trc_text())
    data = read_markers(path)
    assert data.labels == ("a", "b") and data.rate == 100.0
    np.testing.assert_allclose(data.markers[0], [[0.01, 0.02, 0.03], [0.04, 0.05, 0.06]])
    np.testing.assert_array_equal(np.isnan(data.markers[:, :, 0]), [[False, False], [True, False], [False, True]])
