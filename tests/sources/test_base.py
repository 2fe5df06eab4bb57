"""MarkerData and the checks every source shares (sources/base.py)."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import MarkerData, read_markers, write_markers
from artic_est.sources.base import check_idle_timeout, checked, estimate_rate, unit_scale

from recordings import LABELS, recording


def test_no_label_in_common_is_refused(tmp_path):
    write_markers(tmp_path / "x.npz", recording())
    with pytest.raises(MarkerDataError, match="no marker label in common"):
        read_markers(tmp_path / "x.npz", names=["thumb", "index"])


def test_duplicate_labels_are_refused(tmp_path):
    (tmp_path / "x.csv").write_text("time,a_x,a_y,a_z,a_x,a_y,a_z\n0,1,2,3,4,5,6\n0.01,1,2,3,4,5,6\n")
    with pytest.raises(MarkerDataError, match="'a' appears twice"):
        read_markers(tmp_path / "x.csv")


def test_inf_in_a_file_is_refused(tmp_path):
    data = recording()
    markers = data.markers.copy()
    markers[5, 0, 1] = np.inf
    np.savez(tmp_path / "x.npz", time=data.times, markers=markers, labels=np.array(LABELS))
    with pytest.raises(MarkerDataError, match="x.npz: markers: contains inf"):
        read_markers(tmp_path / "x.npz")


@pytest.mark.parametrize(
    ("times", "markers", "labels", "rate", "message"),
    [
        (np.zeros((2, 1)), np.zeros((2, 1, 3)), ("a",), 100.0, r"^times: shape \(2, 1\) is not \(T,\)"),
        (np.arange(3.0), np.zeros((2, 1, 3)), ("a",), 100.0, r"^markers: shape \(2, 1, 3\) is not \(T=3, M, 3\)"),
        (np.arange(2.0), np.zeros((2, 2, 3)), ("a",), 100.0, "^markers: 2 columns but 1 labels"),
        (np.array([0.0, np.nan]), np.zeros((2, 1, 3)), ("a",), 100.0, "^times: contains NaN or inf"),
        (np.array([0.0, 0.2, 0.1]), np.zeros((3, 1, 3)), ("a",), 100.0, r"^times: goes backwards at frame 2 \(0\.2 s -> 0\.1 s\)"),
        (np.arange(2.0), np.zeros((2, 1, 3)), ("a",), 0.0, "^rate: 0.0 Hz is not a positive number"),
    ],
    ids=["times 2-D", "frames and times", "columns and labels", "NaN time", "backwards", "rate"],
)
def test_marker_data_refuses_what_it_cannot_hold_naming_the_field(times, markers, labels, rate, message):
    with pytest.raises(MarkerDataError, match=message) as error:
        MarkerData(times, markers, labels, rate)
    assert "\n" not in str(error.value)


def test_head_and_iteration():
    data = recording(n_frames=50, rate=100.0, t0=2.0)
    head = data.head(0.1)
    assert len(head) == 11 and head.times[-1] == pytest.approx(2.1)  # the frame at 0.1 s included
    assert np.array_equal(head.markers, data.markers[:11], equal_nan=True) and head.labels == data.labels
    frames = list(data)
    assert len(frames) == len(data) and frames[3][0] == data.times[3]
    assert np.array_equal(frames[3][1], data.markers[3], equal_nan=True)


def test_matched_reorders_by_label_and_misses_an_absent_marker(capsys):
    data = recording()
    out = data.matched(["m3", "zz", "m1"], source="trial.c3d")
    assert out.labels == ("m3", "zz", "m1")
    assert np.array_equal(out.markers[:, 0], data.markers[:, 2], equal_nan=True)
    assert np.array_equal(out.markers[:, 2], data.markers[:, 0], equal_nan=True)
    assert np.isnan(out.markers[:, 1]).all()
    err = capsys.readouterr().err
    assert "trial.c3d: model markers absent from the data, treated as missing: ['zz']" in err
    assert "ignoring labels the model does not use: ['m2', 'm4']" in err


def test_checked_makes_a_partly_missing_marker_missing_in_all_three():
    markers = np.ones((2, 1, 3))
    markers[1, 0, 2] = np.nan
    data = checked("x.csv", [0.0, 0.01], markers, ["a"], 100.0)
    assert np.isnan(data.markers[1, 0]).all() and not np.isnan(data.markers[0]).any()
    assert not np.isnan(markers[1, 0, :2]).any()  # the caller's array is left alone
    with pytest.raises(MarkerDataError, match=r"^x\.csv: no frames"):
        checked("x.csv", [], np.zeros((0, 1, 3)), ["a"], 100.0)


def test_units_rates_and_timeouts():
    assert unit_scale(" MM ", "x.trc: Units") == 1e-3 and unit_scale("cm", "u") == 1e-2 and unit_scale("m", "u") == 1.0
    with pytest.raises(MarkerDataError, match=r"^x\.trc: Units: unknown length unit 'in'; write one of \['cm', 'm', 'mm'\]"):
        unit_scale("in", "x.trc: Units")
    assert estimate_rate(np.arange(10) / 480.0, "x") == pytest.approx(480.0)
    with pytest.raises(MarkerDataError, match="cannot tell the frame rate from 1 frame"):
        estimate_rate(np.zeros(1), "x")
    with pytest.raises(MarkerDataError, match="the timestamps do not advance"):
        estimate_rate(np.zeros(5), "x")
    check_idle_timeout(0.5)
    with pytest.raises(MarkerDataError, match=r"^timeout: 0 s is not > 0"):
        check_idle_timeout(0)
