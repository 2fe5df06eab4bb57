"""MeshCat's set_transform command, msgpack-encoded by hand: the fast path of a Scene's redraw."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def _msgpack_str(text: str) -> bytes:
    data = text.encode("utf-8")
    if len(data) < 32:
        return bytes([0xA0 | len(data)]) + data
    return (b"\xd9" + bytes([len(data)]) if len(data) < 256 else b"\xda" + len(data).to_bytes(2, "big")) + data


_FLOAT64 = np.zeros((16, 9), np.uint8)
_FLOAT64[:, 0] = 0xCB  # msgpack float 64 marker


def _pack_set_transform(path: str, matrix: Array) -> bytes:
    """MeshCat's set_transform command, msgpack-encoded as meshcat-python's umsgpack would (10x faster).

    {"type": "set_transform", "path": path, "matrix": 16 float64, column-major}.
    """
    floats = _FLOAT64.copy()
    floats[:, 1:] = np.ascontiguousarray(matrix.T, dtype=">f8").reshape(16, 1).view(np.uint8)
    return b"".join(
        (b"\x83", _msgpack_str("type"), _msgpack_str("set_transform"), _msgpack_str("path"), _msgpack_str(path),
         _msgpack_str("matrix"), b"\xdc\x00\x10", floats.tobytes())
    )  # fmt: skip
