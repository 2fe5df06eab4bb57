"""NPZ marker files (sources/npz.py): what they hold, the rate when they hold none."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources import read_markers
from artic_est.sources.npz import read_npz, write_npz

from recordings import LABELS, recording


def test_npz_without_rate_estimates_it(tmp_path):
    data = recording(rate=480.0)
    np.savez(tmp_path / "x.npz", time=data.times, markers=data.markers, labels=np.array(LABELS))
    assert read_markers(tmp_path / "x.npz").rate == pytest.approx(480.0)


def test_write_npz_is_exact_and_keeps_the_rate(tmp_path):
    data = recording(seed=3, rate=240.0)
    write_npz(tmp_path / "x.npz", data)
    back = read_npz(tmp_path / "x.npz")
    assert back.labels == data.labels and back.rate == 240.0
    assert np.array_equal(back.times, data.times) and np.array_equal(back.markers, data.markers, equal_nan=True)


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        ({"time": [0.0, 0.01], "markers": np.zeros((2, 1, 3))}, r"no \['labels'\] in the archive"),
        ({"time": [0.0, 0.01], "markers": np.zeros((2, 1, 3)), "labels": [1.0]}, "labels are float64 of shape"),
        ({"time": [0.0, 0.01], "markers": np.zeros((2, 1, 3)), "labels": ["a"], "rate": -5.0}, r"rate is -5\.0; store the capture rate"),
        ({"time": [0.0, 0.01], "markers": np.zeros((2, 1, 3)), "labels": np.array(["a"], dtype=object)}, "holds Python objects"),
    ],
    ids=["no labels", "labels not strings", "negative rate", "object array"],
)
def test_what_an_archive_lacks_is_named(tmp_path, arrays, message):
    np.savez(tmp_path / "x.npz", **{key: np.asarray(value) for key, value in arrays.items()})
    with pytest.raises(MarkerDataError, match=r"x\.npz: " + message) as error:
        read_npz(tmp_path / "x.npz")
    assert "\n" not in str(error.value)


def test_a_file_that_is_no_archive_is_refused(tmp_path):
    (tmp_path / "x.npz").write_text("time,a_x\n")
    np.save(tmp_path / "one.npy", np.zeros(3))
    (tmp_path / "one.npy").rename(tmp_path / "one.npz")
    with pytest.raises(MarkerDataError, match="not an NPZ archive"):
        read_npz(tmp_path / "x.npz")
    with pytest.raises(MarkerDataError, match="a single .npy array, not an NPZ archive"):
        read_npz(tmp_path / "one.npz")
