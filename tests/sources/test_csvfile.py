"""Marker CSV files (sources/csvfile.py): a malformed header or cell named by line and column."""

from __future__ import annotations

import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import read_markers


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("tim,a_x,a_y,a_z\n0,1,2,3\n", "line 1, column 1 'tim'"),
        ("# units: mm\ntime,a_x,a_y\n0,1,2\n", "line 2, column 4: expected 'a_z', found the end of the line"),
        ("time,a_x,b_y,a_z\n0,1,2,3\n", "line 1, column 3: expected 'a_y', found 'b_y'"),
        ("time,a,a_y,a_z\n0,1,2,3\n", "line 1, column 2 'a'"),
    ],
)
def test_csv_malformed_header_names_line_and_column(tmp_path, text, where):
    (tmp_path / "x.csv").write_text(text)
    with pytest.raises(MarkerDataError, match="x.csv: " + where):
        read_markers(tmp_path / "x.csv")


@pytest.mark.parametrize(
    ("cell", "where"),
    [("abc", "line 4, column 3 'a_y': 'abc' is not a number"), ("inf", "line 4, column 3 'a_y': 'inf' is infinite")],
)
def test_csv_bad_cell_names_line_and_column(tmp_path, cell, where):
    (tmp_path / "x.csv").write_text(f"# units: mm\ntime,a_x,a_y,a_z\n0.00,1,2,3\n0.01,1,{cell},3\n0.02,1,2,3\n")
    with pytest.raises(MarkerDataError, match=where):
        read_markers(tmp_path / "x.csv")


def test_csv_row_without_time_or_with_extra_cells(tmp_path):
    (tmp_path / "x.csv").write_text("time,a_x,a_y,a_z\n0.00,1,2,3\n,1,2,3\n")
    with pytest.raises(MarkerDataError, match="line 3, column 1 'time': no value"):
        read_markers(tmp_path / "x.csv")
    (tmp_path / "x.csv").write_text("time,a_x,a_y,a_z\n0.00,1,2,3\n0.01,1,2,3,4\n")
    with pytest.raises(MarkerDataError, match="line 3: 5 cells"):
        read_markers(tmp_path / "x.csv")
