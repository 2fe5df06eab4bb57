"""C3D files (sources/c3d.py): ezc3d's and our own, units, and every damaged file refused in bounded time."""

from __future__ import annotations

import os
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import MarkerData, read_markers, write_markers
from artic_est.sources import c3d as c3d_module
from artic_est.sources.c3d import read_c3d, write_c3d

from recordings import assert_same, point_rate_offset, recording

pytestmark = pytest.mark.timeout(20)  # a reader that hangs on a bad file fails, never blocks the run


@pytest.fixture
def c3d_bytes(tmp_path) -> bytes:
    write_c3d(tmp_path / "good.c3d", recording(seed=4, n_frames=64))
    return (tmp_path / "good.c3d").read_bytes()

def test_c3d_in_mm_reads_back_in_m(tmp_path):
    data = recording(seed=2)
    write_c3d(tmp_path / "rec.c3d", data)
    raw = ezc3d.c3d(str(tmp_path / "rec.c3d"))
    assert raw["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    np.testing.assert_allclose(raw["data"]["points"][:3, 0, :].T, 1000 * data.markers[:, 0], atol=1e-4)
    read = read_markers(tmp_path / "rec.c3d")
    np.testing.assert_allclose(read.markers[:, 0], data.markers[:, 0], atol=1e-7)


def test_c3d_written_by_ezc3d_is_matched_to_names_out_of_order(tmp_path, capsys):
    path = str(tmp_path / "foreign.c3d")
    labels = ("LASI", "RASI", "LPSI", "RPSI")
    rng = np.random.default_rng(3)
    xyz_mm = 1000 * (rng.uniform(-0.2, 0.2, (3, 4, 40)) + np.array([0.0, 0.0, 1.0])[:, None, None])
    xyz_mm[:, 2, 10:15] = np.nan
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["data"]["points"] = np.concatenate([xyz_mm, np.ones((1, 4, 40))])
    c3d.write(path)

    data = read_markers(path, names=["RPSI", "LPSI", "LASI", "HEAD"])
    assert data.labels == ("RPSI", "LPSI", "LASI", "HEAD")
    assert data.rate == 100 and data.times[1] == pytest.approx(0.01)
    for j, label in enumerate(data.labels[:3]):
        np.testing.assert_allclose(data.markers[:, j], xyz_mm[:, labels.index(label)].T / 1000, atol=1e-7)
    assert np.isnan(data.markers[10:15, 1]).all() and not np.isnan(data.markers[15:, 1]).any()
    assert np.isnan(data.markers[:, 3]).all()
    err = capsys.readouterr().err
    assert "HEAD" in err and "RASI" in err


def test_c3d_without_units_is_taken_as_mm_with_a_warning(tmp_path, capsys):
    path = str(tmp_path / "nounits.c3d")
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [50]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("a",)
    c3d["data"]["points"] = np.concatenate([np.full((3, 1, 5), 250.0), np.ones((1, 1, 5))])
    c3d.write(path)
    data = read_c3d(path)
    np.testing.assert_allclose(data.markers, 0.25)
    assert "assuming mm" in capsys.readouterr().err


@pytest.mark.parametrize("cut", ["0", "100", "511", "700", "1024", "half", "size-520"])
def test_truncated_c3d_is_refused_never_hangs(tmp_path, c3d_bytes, cut):
    # ezc3d pads up to 512 bytes after the data, so size-520 is the first cut sure to lose data.
    size = len(c3d_bytes)
    length = {"half": size // 2, "size-520": size - 520}.get(cut) or int(cut)
    path = tmp_path / "cut.c3d"
    path.write_bytes(c3d_bytes[:length])
    with pytest.raises(MarkerDataError, match=r"truncated C3D file|not a C3D file") as error:
        read_markers(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_c3d_cut_in_its_padding_still_reads(tmp_path, c3d_bytes):
    (tmp_path / "good.c3d").write_bytes(c3d_bytes[:-10])
    assert_same(read_markers(tmp_path / "good.c3d"), recording(seed=4, n_frames=64), tol_m=1e-7, tol_s=1e-12)


def test_text_file_renamed_c3d_is_refused(tmp_path):
    path = tmp_path / "notes.c3d"
    path.write_text("time,a_x,a_y,a_z\n" * 100)
    with pytest.raises(MarkerDataError, match="not a C3D file"):
        read_markers(path)


def test_c3d_with_damaged_parameters_is_refused_in_bounded_time(tmp_path, c3d_bytes):
    raw = bytearray(c3d_bytes)
    raw[point_rate_offset(raw) + 4] = 159  # the description length after POINT:RATE: ezc3d 1.7.2 spins on it
    (tmp_path / "bad.c3d").write_bytes(raw)
    with pytest.raises(MarkerDataError, match="bad.c3d"):
        read_c3d(tmp_path / "bad.c3d", timeout_s=3)


@pytest.mark.parametrize(
    ("child", "message"),
    [("while True: pass", "did not finish"), ("import os; os.abort()", "crashed"), ("import sys; sys.exit('ezc3d: boom')", "boom")],
)
def test_c3d_parser_hang_crash_or_error_is_one_clear_error(tmp_path, c3d_bytes, monkeypatch, child, message):
    (tmp_path / "x.c3d").write_bytes(c3d_bytes)
    monkeypatch.setattr(c3d_module, "_CHILD", child)
    with pytest.raises(MarkerDataError, match=message):
        read_c3d(tmp_path / "x.c3d", timeout_s=2)


def test_c3d_writer_failing_midway_leaves_nothing(tmp_path, monkeypatch):
    def half_write(self, path, **options):
        Path(path).write_bytes(b"\x02\x50" + bytes(300))
        raise RuntimeError("disk went away")

    monkeypatch.setattr(ezc3d.c3d, "write", half_write)
    with pytest.raises(MarkerDataError, match="disk went away"):
        write_markers(tmp_path / "x.c3d", recording())
    assert os.listdir(tmp_path) == []


def test_c3d_writer_refuses_uneven_times(tmp_path):
    data = recording()
    uneven = MarkerData(data.times ** 1.1, data.markers, data.labels, data.rate)
    with pytest.raises(MarkerDataError, match="constant rate"):
        write_markers(tmp_path / "x.c3d", uneven)
    assert os.listdir(tmp_path) == []
