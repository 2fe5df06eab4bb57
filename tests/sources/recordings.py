"""What the tests of tests/sources share: a small recording with gaps, its comparison, a TRC text, LSL MoCap channels,
a NaN-aware equality."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from artic_est.sources import MarkerData

from conftest import assert_close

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


def point_rate_offset(raw: bytes) -> int:
    """Byte offset of the POINT:RATE value (float 100) in a file our writer made."""
    return raw.index(b"RATE\t\x00\x04\x00" + struct.pack("<f", 100.0)) + 8


def mocap_channels(markers: list[str], unit: str | None = "millimeters", marker_tag: bool = True) -> list[dict[str, str]]:
    """The desc/channels/channel fields of an LSL MoCap stream: x, y, z per marker (label, marker, type, unit)."""
    channels = []
    for marker in markers:
        for axis in "XYZ":
            fields = {"label": f"{marker}_{axis}"}
            if marker_tag:
                fields.update(marker=marker, type=f"Position{axis}")
            if unit is not None:
                fields["unit"] = unit
            channels.append(fields)
    return channels


def assert_equal_with_nan(actual: np.ndarray, expected: np.ndarray) -> None:
    """The same shape, NaN in the same places, equal values elsewhere."""
    assert actual.shape == expected.shape
    assert np.array_equal(np.isnan(actual), np.isnan(expected))
    assert_close(actual[~np.isnan(actual)], expected[~np.isnan(expected)], atol=0)
