"""QTM's RT protocol pieces (sources/qtm_protocol.py): the address, the packet header, the 3D rows."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources.qtm_protocol import HEADER, LABELLED_ROW, PACKET_XML, UNLABELLED_ROW, packet, parse_qtm_url, text_packet


@pytest.mark.parametrize(
    ("url", "address"),
    [("qtm://127.0.0.1", ("127.0.0.1", 22223)), ("qtm://qtm-pc:22224", ("qtm-pc", 22224)), ("qtm://[::1]", ("::1", 22223)),
     ("qtm://[::1]:0", ("::1", 0))],  # fmt: skip
)
def test_good_urls(url: str, address: tuple[str, int]) -> None:
    assert parse_qtm_url(url) == address


@pytest.mark.parametrize(
    "url", ["127.0.0.1", "qtm://", "qtm://:22223", "qtm://127.0.0.1:", "qtm://127.0.0.1:99999", "qtm://::1", "udp://127.0.0.1:1",
            "qtm://host/path", "qtm://[::1]x"]  # fmt: skip
)
def test_bad_urls_are_one_line_errors(url: str) -> None:
    with pytest.raises(MarkerDataError, match=r"^url: .* is not a QTM address; write qtm://HOST\[:PORT\] \(port 22223 by default\)"):
        parse_qtm_url(url)


def test_a_packet_is_its_size_and_type_then_its_body() -> None:
    raw = text_packet(PACKET_XML, "<QTM é/>")
    size, kind = HEADER.unpack_from(raw)
    assert (size, kind) == (len(raw), PACKET_XML) and raw.endswith(b"\0")
    assert raw[HEADER.size : -1].decode("ascii") == "<QTM &#233;/>"  # ASCII on the wire, the rest as XML references
    assert packet(4) == HEADER.pack(8, 4)


def test_the_3d_rows_are_float32_mm_and_an_id() -> None:
    assert LABELLED_ROW.itemsize == 4 and UNLABELLED_ROW.itemsize == 16
    rows = np.zeros(2, UNLABELLED_ROW)
    rows["xyz"], rows["id"] = [[1.5, 2, 3], [4, 5, 6]], [7, 9]
    back = np.frombuffer(rows.tobytes(), UNLABELLED_ROW)
    assert back["id"].tolist() == [7, 9] and back["xyz"][0].tolist() == [1.5, 2.0, 3.0]
