"""Marker files by extension (sources/files.py): round trips in every format and unit, what every reader refuses,
the writers' atomic output, the scale check."""

from __future__ import annotations

import os
import struct
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import MarkerData, check_scale, read_markers, write_markers
from artic_est.sources.c3d import write_c3d
from artic_est.sources.csvfile import write_csv
from artic_est.sources.trc import write_trc

from recordings import LABELS, assert_same, point_rate_offset, recording, trc_text

pytestmark = pytest.mark.timeout(20)  # a reader that hangs on a bad file fails, never blocks the run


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
    assert f"{key} is 3 but the file has 2 rows: it looks truncated" in str(error.value)
    assert str(error.value).endswith("export it again, or pass `allow_truncated` to read the 2 rows")
    assert len(read_markers(path, allow_truncated=True)) == 2
    assert f"{key} is 3 but the file has 2 rows" in capsys.readouterr().err


@pytest.fixture
def c3d_bytes(tmp_path) -> bytes:
    write_c3d(tmp_path / "good.c3d", recording(seed=4, n_frames=64))
    return (tmp_path / "good.c3d").read_bytes()


def test_a_rate_of_zero_is_refused_in_every_format_that_stores_one(tmp_path, c3d_bytes):
    (tmp_path / "x.trc").write_text(trc_text(rate="0"))
    (tmp_path / "x.tsv").write_text("FREQUENCY\t0\nMARKER_NAMES\ta\n1\t2\t3\n")
    data = recording()
    np.savez(tmp_path / "x.npz", time=data.times, markers=data.markers, labels=np.array(LABELS), rate=0.0)
    raw = bytearray(c3d_bytes)
    offset = point_rate_offset(raw)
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
