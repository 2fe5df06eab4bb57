"""QTM's real-time (RT) protocol, version 1.25, little-endian over TCP: the address, the packets, the 3D components.

Shared by the client source (`qtm.py`, which talks through `qtm-rt` and decodes the 3D components
itself) and the simulated QTM (`qtm_server.py`, which packs them). Address: ``qtm://HOST[:PORT]``,
port 22223 (QTM's little-endian RT port) by default, IPv6 in brackets.

Every packet starts with an 8-byte header, uint32 size (of the whole packet, header included) and
uint32 type: 0 Error, 1 Command, 2 XML, 3 Data, 4 NoMoreData, 6 Event. Error, Command and XML
bodies are ASCII text ending in NUL; an Event body is one byte (the event number); NoMoreData has
none. A Data packet's body and its 3D components are described in `qtm_server`.
"""

from __future__ import annotations

import struct

import numpy as np

from ..errors import MarkerDataError

DEFAULT_PORT = 22223
"""QTM's RT port for little-endian TCP clients."""
RT_VERSION = "1.25"
"""The RT protocol version: the one the client asks for, whose formats the simulated QTM speaks (qtm-rt's default)."""

PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_NO_MORE_DATA, PACKET_EVENT = 0, 1, 2, 3, 4, 6
EVENT_CONNECTED, EVENT_RT_FROM_FILE_STOPPED = 1, 9

HEADER = struct.Struct("<II")  # size [bytes, header included], type
DATA_HEADER = struct.Struct("<qII")  # timestamp [µs], frame number, component count
COMPONENT_HEADER = struct.Struct("<II")  # size [bytes, header included], type
MARKER_COUNT = struct.Struct("<IHH")  # marker count, 2D drop rate, 2D out-of-sync rate
LABELLED_ROW = np.dtype("<f4")  # 3D: x, y, z [mm] per label
UNLABELLED_ROW = np.dtype([("xyz", "<f4", (3,)), ("id", "<u4")])  # 3DNoLabels: x, y, z [mm], id

COMPONENTS = {"3d": 1, "3dnolabels": 2, "3dres": 9, "3dnolabelsres": 10}
"""The 3D components served: name in StreamFrames -> component type."""


def parse_qtm_url(url: str) -> tuple[str, int]:
    """(host, port) of 'qtm://HOST[:PORT]' (port 22223 by default; IPv6 in brackets), or a one-line MarkerDataError."""
    prefix = "qtm://"
    rest = url[len(prefix) :] if url.startswith(prefix) else ""
    host, port_text = rest, str(DEFAULT_PORT)
    if rest.startswith("["):
        end = rest.find("]")
        host, tail = (rest[1:end], rest[end + 1 :]) if end > 0 else ("", "")
        if tail:
            port_text = tail[1:] if tail.startswith(":") else ""
    elif ":" in rest:
        host, _, port_text = rest.partition(":")
    if not host or "/" in host or ":" in host and not rest.startswith("[") or not port_text.isdigit() or int(port_text) > 65535:
        raise MarkerDataError(
            f"url: {url!r} is not a QTM address; write qtm://HOST[:PORT] (port {DEFAULT_PORT} by default), e.g. qtm://127.0.0.1"
        )
    return host, int(port_text)


def packet(kind: int, body: bytes = b"") -> bytes:
    """An RT packet: the 8-byte header (size, type) then the body."""
    return HEADER.pack(HEADER.size + len(body), kind) + body


def text_packet(kind: int, text: str) -> bytes:
    """An Error, Command or XML packet: the text, NUL-terminated."""
    return packet(kind, text.encode("ascii", "xmlcharrefreplace") + b"\0")
