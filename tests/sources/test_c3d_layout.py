"""The C3D byte layout (sources/c3d_layout.py): header, parameters and frame count read without ezc3d; recordings
beyond 65,535 frames written, read back whole (by us and by ezc3d), never silently cut."""

from __future__ import annotations

import re
import struct
import time
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import MarkerData
from artic_est.sources.c3d import read_c3d, write_c3d
from artic_est.sources.c3d_layout import WORD, ezc3d_frames, frame_count, read_layout, read_to_end

pytestmark = pytest.mark.timeout(120)

RATE = 480.0
N_FRAMES = 288_000  # 10 minutes at 480 Hz, past the 16-bit 65,535 of the C3D header and POINT:FRAMES
LABELS = ("tip", "knuckle")


def long_recording(n_frames: int = N_FRAMES, t0: float = 0.0) -> MarkerData:
    """Two markers moving slowly around (0, 0, 0.5) m, each missing (NaN) in 1% of the frames."""
    rng = np.random.default_rng(7)
    times = (round(t0 * RATE) + np.arange(n_frames)) / RATE
    markers = np.array([0.0, 0.0, 0.5]) + 0.1 * np.sin(times[:, None, None] * rng.uniform(0.5, 3.0, (1, len(LABELS), 3)))
    markers[rng.random((n_frames, len(LABELS))) < 0.01] = np.nan
    return MarkerData(times, markers, LABELS, RATE)


def float32_mm(markers_m: np.ndarray) -> np.ndarray:
    """Positions as a float-point C3D in mm holds them, back in [m]: the file's precision."""
    return np.float32(markers_m / 1e-3).astype(float) * 1e-3


@pytest.fixture(scope="module")
def long_file(tmp_path_factory) -> tuple[Path, MarkerData, float]:
    """A 288,000-frame C3D written by write_c3d, the recording, and the seconds the write took."""
    path = tmp_path_factory.mktemp("long") / "ten_minutes.c3d"
    data = long_recording()
    start = time.perf_counter()
    write_c3d(path, data)
    return path, data, time.perf_counter() - start


def value_offset(raw: bytes, name: bytes) -> int:
    """File byte of the value of the scalar numeric parameter `name` (its record: name, link, type, 0 dims, value)."""
    n_chars = re.escape(bytes([len(name)])) + b"|" + re.escape(bytes([256 - len(name)]))  # negative: locked
    match = re.search(rb"(?:" + n_chars + rb")[\x01-\x7f]" + re.escape(name) + rb"..[\x01\x02\x04]\x00", raw[512:], re.S)
    assert match, f"no parameter {name!r}"
    return 512 + match.end()


def vicon_style(raw: bytes) -> bytearray:
    """The long file as Vicon-like writers lay it out: header frames 1..65535, POINT:FRAMES 65535, padding after the data;
    the real count only in POINT:LONG_FRAMES and TRIAL. ezc3d alone reads 65,535 frames of it."""
    out = bytearray(raw)
    struct.pack_into("<2H", out, 6, 1, 0xFFFF)
    struct.pack_into("<H", out, value_offset(out, b"FRAMES"), 0xFFFF)
    return out + bytes(300)


def assert_one_line_error(path: Path, match: str) -> None:
    with pytest.raises(MarkerDataError, match=match) as error:
        read_c3d(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_ten_minutes_at_480_hz_round_trip_exactly(long_file):
    path, data, write_s = long_file
    start = time.perf_counter()
    back = read_c3d(path)
    read_s = time.perf_counter() - start
    print(f"288,000 frames x {len(LABELS)} markers: write {write_s:.2f} s, read {read_s:.2f} s")
    assert len(back) == N_FRAMES and back.labels == LABELS and back.rate == RATE
    np.testing.assert_array_equal(back.times, data.times)
    np.testing.assert_array_equal(back.markers, float32_mm(data.markers))  # NaN where missing, else to the bit


def test_ezc3d_itself_reads_every_frame_and_the_real_count(long_file):
    path, data, _ = long_file
    c3d = ezc3d.c3d(str(path))
    assert c3d["data"]["points"].shape == (4, len(LABELS), N_FRAMES)
    assert c3d["parameters"]["POINT"]["LONG_FRAMES"]["value"][0] == N_FRAMES
    np.testing.assert_array_equal(c3d["parameters"]["TRIAL"]["ACTUAL_END_FIELD"]["value"], [N_FRAMES % 65536, N_FRAMES // 65536])
    xyz_mm = c3d["data"]["points"][:3, :, -1].T
    visible = ~np.isnan(data.markers[-1]).any(axis=1)
    np.testing.assert_array_equal(xyz_mm[visible] * 1e-3, float32_mm(data.markers[-1])[visible])


def test_long_recording_starting_late_keeps_its_first_frame(tmp_path):
    data = long_recording(n_frames=70_000, t0=200.0)  # first frame 96,000: beyond the header's 16 bits too
    write_c3d(tmp_path / "late.c3d", data)
    back = read_c3d(tmp_path / "late.c3d")
    np.testing.assert_array_equal(back.times, data.times)
    np.testing.assert_array_equal(back.markers, float32_mm(data.markers))


def test_long_file_from_a_vicon_style_writer_is_read_whole(tmp_path, long_file):
    path, data, _ = long_file
    (tmp_path / "vicon.c3d").write_bytes(vicon_style(path.read_bytes()))
    back = read_c3d(tmp_path / "vicon.c3d")
    np.testing.assert_array_equal(back.times, data.times)
    np.testing.assert_array_equal(back.markers, float32_mm(data.markers))


def test_count_stuck_at_65535_with_more_data_is_refused(tmp_path, long_file):
    raw = vicon_style(long_file[0].read_bytes())
    raw = raw.replace(b"LONG_FRAMES", b"LONG_FRAMEZ").replace(b"TRIAL", b"TRIAX")  # no real count left
    (tmp_path / "overflow.c3d").write_bytes(raw)
    assert_one_line_error(tmp_path / "overflow.c3d", r"POINT:FRAMES gives 65535 frames but the data section holds 288\d\d\d")


def test_count_wrapped_past_16_bits_is_refused(tmp_path, long_file):
    raw = bytearray(long_file[0].read_bytes().replace(b"LONG_FRAMES", b"LONG_FRAMEZ").replace(b"TRIAL", b"TRIAX"))
    struct.pack_into("<2H", raw, 6, 1, N_FRAMES % 65536)  # what a writer keeping only the low 16 bits leaves
    struct.pack_into("<H", raw, value_offset(raw, b"FRAMES"), N_FRAMES % 65536)
    (tmp_path / "wrapped.c3d").write_bytes(raw)
    assert_one_line_error(tmp_path / "wrapped.c3d", rf"gives {N_FRAMES % 65536} frames but the data section holds {N_FRAMES}")


@pytest.mark.parametrize(
    ("claimed", "message"),
    [(N_FRAMES + 1000, "truncated C3D file: POINT:LONG_FRAMES announces 289000 frames"), (200_000, "LONG_FRAMES gives 200000 frames")],
)
def test_long_frames_that_disagree_with_the_file_size_are_refused(tmp_path, long_file, claimed, message):
    raw = bytearray(long_file[0].read_bytes())
    struct.pack_into("<f", raw, value_offset(raw, b"LONG_FRAMES"), float(claimed))
    (tmp_path / "lie.c3d").write_bytes(raw)
    assert_one_line_error(tmp_path / "lie.c3d", message)


def test_truncated_long_file_is_refused_never_cut(tmp_path, long_file):
    raw = long_file[0].read_bytes()
    (tmp_path / "cut.c3d").write_bytes(raw[: len(raw) // 2])
    assert_one_line_error(tmp_path / "cut.c3d", rf"truncated C3D file: POINT:LONG_FRAMES announces {N_FRAMES} frames")


def test_the_layout_of_a_short_file_is_its_header_and_parameters(tmp_path):
    """A 200-frame, 2-marker float file of ours: the layout read by hand agrees with ezc3d and with the data."""
    path = tmp_path / "short.c3d"
    write_c3d(path, long_recording(200, t0=1.0))
    layout = read_layout(str(path))
    raw = ezc3d.c3d(str(path))
    assert layout.order == "<" and layout.frame_bytes == 4 * len(LABELS) * 4  # X, Y, Z, residual: float32 each
    assert layout.number("POINT", "USED") == len(LABELS) == raw["parameters"]["POINT"]["USED"]["value"][0]
    assert layout.number("POINT", "RATE") == RATE and layout.number("POINT", "NO_SUCH") is None
    assert frame_count(str(path), layout) == (round(1.0 * RATE), 200)  # first frame (0-based), count
    assert layout.held() >= 200 and ezc3d_frames(layout) == 200


def test_read_to_end_makes_ezc3d_read_every_frame_of_a_file_that_hides_its_count(tmp_path, long_file):
    path, data, _ = long_file
    patched = tmp_path / "vicon.c3d"
    patched.write_bytes(vicon_style(path.read_bytes()))
    layout = read_layout(str(patched))
    assert ezc3d_frames(layout) == WORD  # ezc3d alone stops at 65,535
    read_to_end(str(patched), layout, len(data))
    assert ezc3d_frames(read_layout(str(patched))) == len(data) == ezc3d.c3d(str(patched))["data"]["points"].shape[2]


@pytest.mark.parametrize(
    ("head", "message"),
    [
        (b"", "the file is empty"),
        (b"\x02\x00" + bytes(600), "byte 2 is not the C3D key"),
        (b"\x02\x50" + bytes(100), "less than the 512-byte header"),
    ],
    ids=["empty", "no key", "short header"],
)
def test_what_is_no_c3d_header_is_refused(tmp_path, head, message):
    (tmp_path / "x.c3d").write_bytes(head)
    with pytest.raises(MarkerDataError, match=message):
        read_layout(str(tmp_path / "x.c3d"))
