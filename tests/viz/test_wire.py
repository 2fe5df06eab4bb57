"""The set_transform fast path (viz/wire.py): byte for byte what meshcat-python's umsgpack sends."""

from __future__ import annotations

import numpy as np
import pytest
import umsgpack

from artic_est.viz.wire import _pack_set_transform

from conftest import assert_close


@pytest.mark.parametrize("length", [10, 31, 32, 255, 256, 300], ids=lambda n: f"path of {n} bytes")
def test_the_bytes_are_umsgpacks_for_every_path_length(length: int) -> None:
    """msgpack strings change their header at 32 and 256 bytes: every width packs as umsgpack does."""
    path = "/meshcat/" + "é" * ((length - 9) // 2) + "x" * ((length - 9) % 2)
    assert len(path.encode()) == length
    matrix = np.random.default_rng(length).normal(size=(4, 4))
    expected = umsgpack.packb({"type": "set_transform", "path": path, "matrix": [float(v) for v in matrix.T.ravel()]})
    assert _pack_set_transform(path, matrix) == expected


def test_the_matrix_travels_column_major() -> None:
    matrix = np.arange(16.0).reshape(4, 4)
    message = umsgpack.unpackb(_pack_set_transform("/a", matrix))
    assert message["type"] == "set_transform" and message["path"] == "/a"
    assert_close(np.array(message["matrix"]).reshape(4, 4).T, matrix, atol=0)
