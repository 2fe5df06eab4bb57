"""Marker files: round trips, real and foreign files, and every way a file can be bad."""

from __future__ import annotations

import os
import struct
from pathlib import Path
from types import SimpleNamespace

import ezc3d
import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import MarkerData, check_scale, read_markers, write_markers
from artic_est.sources import c3d as c3d_module
from artic_est.sources.c3d import read_c3d, write_c3d
from artic_est.sources.csvfile import write_csv
from artic_est.sources.trc import write_trc

pytestmark = pytest.mark.timeout(20)  # a reader that hangs on a bad file fails, never blocks the run

DATA = Path(__file__).parent / "data"
EXCERPT = DATA / "qualisys_glove_excerpt.tsv"
LABELS = ("m1", "m2", "m3", "m4")


def recording(seed: int = 0, n_frames: int = 150, rate: float = 100.0, t0: float = 0.0) -> MarkerData:
    """Smooth marker trajectories around (0, 0, 0.5) m, each marker but the first with a NaN gap."""
    rng = np.random.default_rng(seed)
    times = t0 + np.arange(n_frames) / rate
    shape = (1, len(LABELS), 3)
    centre = rng.uniform(-0.1, 0.1, shape) + np.array([0.0, 0.0, 0.5])
    wave = np.sin(2 * np.pi * rng.uniform(0.2, 2.0, shape) * times[:, None, None] + rng.uniform(0, 2 * np.pi, shape))
    markers = centre + 0.05 * wave
    for j in range(1, len(LABELS)):
        start = rng.integers(0, n_frames - 20)
        markers[start : start + rng.integers(3, 20), j] = np.nan
    return MarkerData(times, markers, LABELS, rate)


def assert_same(actual: MarkerData, expected: MarkerData, tol_m: float, tol_s: float = 0.0) -> None:
    """Same labels, rate, NaN pattern; times and positions within the tolerances."""
    assert actual.labels == expected.labels
    assert actual.rate == pytest.approx(expected.rate, rel=1e-9)
    np.testing.assert_allclose(actual.times, expected.times, rtol=0, atol=tol_s)
    np.testing.assert_array_equal(np.isnan(actual.markers), np.isnan(expected.markers))
    visible = ~np.isnan(expected.markers)
    assert np.abs(actual.markers[visible] - expected.markers[visible]).max() <= tol_m


def trc_text(rate: str = "100", units: str = "mm") -> str:
    """An OpenSim-style TRC of two markers and three frames: a blank line, an empty cell, a short row."""
    return (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
        f"{rate}\t{rate}\t3\t2\t{units}\t{rate}\t1\t3\n"
        "Frame#\tTime\ta\t\t\tb\n"
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n"
        "\n"
        "1\t0.00\t10\t20\t30\t40\t50\t60\n"
        "2\t0.01\t11\t\t31\t41\t51\t61\n"
        "3\t0.02\t12\t22\t32\n"
    )


# Round trips


@pytest.mark.parametrize(
    ("name", "tol_m"),
    [("rec.c3d", 1e-7), ("rec.trc", 1e-9), ("rec.csv", 0.0), ("rec.npz", 0.0)],  # float32 mm, 1e-6 mm, exact, exact
)
def test_round_trip_keeps_values_times_and_gaps(tmp_path, name, tol_m):
    data = recording(t0=0.5)
    write_markers(tmp_path / name, data)
    assert_same(read_markers(tmp_path / name), data, tol_m, tol_s=1e-12)
    assert os.listdir(tmp_path) == [name]


@pytest.mark.parametrize(("writer", "name"), [(write_c3d, "rec.c3d"), (write_trc, "rec.trc"), (write_csv, "rec.csv")])
@pytest.mark.parametrize("units", ["mm", "cm", "m"])
def test_round_trip_in_every_unit(tmp_path, writer, name, units):
    data = recording(seed=1)
    writer(tmp_path / name, data, units=units)
    assert_same(read_markers(tmp_path / name), data, tol_m=1e-7, tol_s=1e-12)


def test_c3d_in_mm_reads_back_in_m(tmp_path):
    data = recording(seed=2)
    write_c3d(tmp_path / "rec.c3d", data)
    raw = ezc3d.c3d(str(tmp_path / "rec.c3d"))
    assert raw["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    np.testing.assert_allclose(raw["data"]["points"][:3, 0, :].T, 1000 * data.markers[:, 0], atol=1e-4)
    read = read_markers(tmp_path / "rec.c3d")
    np.testing.assert_allclose(read.markers[:, 0], data.markers[:, 0], atol=1e-7)


# Foreign and real files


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


def test_trc_with_blank_line_empty_cell_and_short_row(tmp_path):
    path = tmp_path / "x.trc"
    path.write_text(trc_text())
    data = read_markers(path)
    assert data.labels == ("a", "b") and data.rate == 100.0
    np.testing.assert_allclose(data.markers[0], [[0.01, 0.02, 0.03], [0.04, 0.05, 0.06]])
    np.testing.assert_array_equal(np.isnan(data.markers[:, :, 0]), [[False, False], [True, False], [False, True]])


def test_npz_without_rate_estimates_it(tmp_path):
    data = recording(rate=480.0)
    np.savez(tmp_path / "x.npz", time=data.times, markers=data.markers, labels=np.array(LABELS))
    assert read_markers(tmp_path / "x.npz").rate == pytest.approx(480.0)


# Bad files


def test_missing_file_and_unknown_extension(tmp_path):
    with pytest.raises(MarkerDataError, match="no such file"):
        read_markers(tmp_path / "absent.c3d")
    (tmp_path / "x.xyz").write_text("1,2,3\n")
    with pytest.raises(MarkerDataError, match=r"supported: \.c3d, \.csv, \.npz, \.trc, \.tsv"):
        read_markers(tmp_path / "x.xyz")


@pytest.mark.parametrize("kind", ["trc", "tsv"])
def test_a_truncated_trc_or_tsv_is_refused_unless_allowed(tmp_path, capsys, kind):
    """The header announces 3 frames, the file holds 2: a truncated export, refused in one line naming both counts."""
    path = tmp_path / f"cut.{kind}"
    if kind == "trc":
        path.write_text(trc_text().rsplit("3\t0.02", 1)[0])
        key = "NumFrames"
    else:
        path.write_text("NO_OF_FRAMES\t3\nFREQUENCY\t200\nNO_OF_MARKERS\t1\nMARKER_NAMES\ta\n1.0\t2.0\t3.0\n1.1\t2.1\t3.1\n")
        key = "NO_OF_FRAMES"
    with pytest.raises(MarkerDataError) as error:
        read_markers(path)
    assert f"{key} is 3 but the file has 2 rows: it looks truncated" in str(error.value) and "--allow-truncated" in str(error.value)
    assert len(read_markers(path, allow_truncated=True)) == 2
    assert f"{key} is 3 but the file has 2 rows" in capsys.readouterr().err


def test_more_rows_than_announced_are_read_with_a_warning(tmp_path, capsys):
    path = tmp_path / "long.tsv"
    path.write_text("NO_OF_FRAMES\t1\nFREQUENCY\t200\nNO_OF_MARKERS\t1\nMARKER_NAMES\ta\n1.0\t2.0\t3.0\n1.1\t2.1\t3.1\n")
    assert len(read_markers(path)) == 2
    assert "NO_OF_FRAMES is 1 but the file has 2 rows" in capsys.readouterr().err


@pytest.fixture
def c3d_bytes(tmp_path) -> bytes:
    write_c3d(tmp_path / "good.c3d", recording(seed=4, n_frames=64))
    return (tmp_path / "good.c3d").read_bytes()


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


def _point_rate_offset(raw: bytes) -> int:
    """Byte offset of the POINT:RATE value (float 100) in a file our writer made."""
    return raw.index(b"RATE\t\x00\x04\x00" + struct.pack("<f", 100.0)) + 8


def test_c3d_with_damaged_parameters_is_refused_in_bounded_time(tmp_path, c3d_bytes):
    raw = bytearray(c3d_bytes)
    raw[_point_rate_offset(raw) + 4] = 159  # the description length after POINT:RATE: ezc3d 1.7.2 spins on it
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


def test_no_label_in_common_is_refused(tmp_path):
    write_markers(tmp_path / "x.npz", recording())
    with pytest.raises(MarkerDataError, match="no marker label in common"):
        read_markers(tmp_path / "x.npz", names=["thumb", "index"])


def test_duplicate_labels_are_refused(tmp_path):
    (tmp_path / "x.csv").write_text("time,a_x,a_y,a_z,a_x,a_y,a_z\n0,1,2,3,4,5,6\n0.01,1,2,3,4,5,6\n")
    with pytest.raises(MarkerDataError, match="'a' appears twice"):
        read_markers(tmp_path / "x.csv")


def test_a_rate_of_zero_is_refused_in_every_format_that_stores_one(tmp_path, c3d_bytes):
    (tmp_path / "x.trc").write_text(trc_text(rate="0"))
    (tmp_path / "x.tsv").write_text("FREQUENCY\t0\nMARKER_NAMES\ta\n1\t2\t3\n")
    data = recording()
    np.savez(tmp_path / "x.npz", time=data.times, markers=data.markers, labels=np.array(LABELS), rate=0.0)
    raw = bytearray(c3d_bytes)
    offset = _point_rate_offset(raw)
    raw[offset : offset + 4] = struct.pack("<f", 0.0)
    raw[20:24] = struct.pack("<f", 0.0)  # the header's copy of the rate
    (tmp_path / "x.c3d").write_bytes(raw)
    for name, field in [("x.trc", "DataRate"), ("x.tsv", "FREQUENCY"), ("x.npz", "rate"), ("x.c3d", "POINT:RATE")]:
        with pytest.raises(MarkerDataError, match=f"{name}: .*{field} is 0"):
            read_markers(tmp_path / name)


@pytest.mark.parametrize("name", ["x.c3d", "x.trc", "x.tsv", "x.csv", "x.npz"])
def test_empty_file_is_refused(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(MarkerDataError, match=name):
        read_markers(tmp_path / name)


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("x.csv", "# units: mm\ntime,a_x,a_y,a_z\n"),
        ("x.trc", trc_text().split("\n\n")[0] + "\n\n"),
        ("x.tsv", "NO_OF_FRAMES\t0\nFREQUENCY\t100\nMARKER_NAMES\ta\nFrame\tTime\ta X\ta Y\ta Z\n"),
    ],
)
def test_zero_frames_is_refused(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    with pytest.raises(MarkerDataError, match="no data rows"):
        read_markers(tmp_path / name)


def test_inf_in_a_file_is_refused(tmp_path):
    data = recording()
    markers = data.markers.copy()
    markers[5, 0, 1] = np.inf
    np.savez(tmp_path / "x.npz", time=data.times, markers=markers, labels=np.array(LABELS))
    with pytest.raises(MarkerDataError, match="x.npz: markers: contains inf"):
        read_markers(tmp_path / "x.npz")


# Writers


@pytest.mark.parametrize("name", ["x.c3d", "x.trc", "x.csv", "x.npz"])
def test_writer_refuses_bad_data_and_leaves_no_file(tmp_path, name):
    good = recording()
    bad = SimpleNamespace(times=good.times, markers=good.markers[:, :, :2], labels=good.labels, rate=good.rate)
    with pytest.raises(MarkerDataError, match=r"shape .* is not \(T=150, M, 3\)"):
        write_markers(tmp_path / name, bad)
    folder = tmp_path / f"folder{Path(name).suffix}"
    folder.mkdir()
    with pytest.raises(MarkerDataError, match="is a folder"):
        write_markers(folder, good)
    assert os.listdir(tmp_path) == [folder.name] and os.listdir(folder) == []


@pytest.mark.parametrize("name", ["x.c3d", "x.trc", "x.csv", "x.npz"])
def test_failed_overwrite_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch, name):
    path = tmp_path / name
    write_markers(path, recording(seed=1))
    before = path.read_bytes()

    def refuse(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(MarkerDataError, match="cannot write .No space left on device"):
        write_markers(path, recording(seed=2))
    assert path.read_bytes() == before and os.listdir(tmp_path) == [name]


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


def test_tsv_and_unknown_extensions_are_not_written(tmp_path):
    with pytest.raises(MarkerDataError, match="read only; write one of .c3d, .csv, .npz, .trc"):
        write_markers(tmp_path / "x.tsv", recording())
    with pytest.raises(MarkerDataError, match="unknown marker file type"):
        write_markers(tmp_path / "x.bvh", recording())
    assert os.listdir(tmp_path) == []


# Scale


def test_check_scale_catches_mm_read_as_m_and_the_reverse():
    data = recording()  # spans about 0.2 m
    check_scale(data, model_size_m=0.2, source="trial.csv")
    in_mm = MarkerData(data.times, data.markers * 1000, data.labels, data.rate)
    with pytest.raises(MarkerDataError, match=r"trial.csv: marker coordinates span .* m, implausible .* add a first line '# units: mm'"):
        check_scale(in_mm, model_size_m=0.2, source="trial.csv")
    in_km = MarkerData(data.times, data.markers / 1000, data.labels, data.rate)
    with pytest.raises(MarkerDataError, match="trial.c3d: .* probably in m but read as mm: set POINT:UNITS to m"):
        check_scale(in_km, model_size_m=0.2, source="trial.c3d")
    in_cm = MarkerData(data.times, data.markers * 100, data.labels, data.rate)  # the hint names the unit the scale fits
    with pytest.raises(MarkerDataError, match=r"probably in cm: set Units to cm on line 3"):
        check_scale(in_cm, model_size_m=0.2, source="trial.trc")
