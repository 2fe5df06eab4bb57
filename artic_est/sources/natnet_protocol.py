"""The NatNet wire protocol (Motive's, versions 4.1 and 3.1) and the address of a NatNet server.

Shared by the client source (`natnet.py`, which leaves the parsing to the `natnet` package) and the
simulated Motive (`natnet_server.py`, which packs its packets with the encoders here).

Address: ``natnet://HOST[:COMMAND_PORT][?data=DATA_PORT]``, IPv4 or a host name; the command port
is 1510 and the data port 1511 unless given (Motive's defaults).

Packets, little-endian, each ``uint16 message id, uint16 payload size [bytes], payload``:

* NAT_CONNECT (0) and NAT_KEEPALIVE (10) from the client: the payload is ignored.
* NAT_SERVERINFO (1), 279 bytes: ``char[256] application name (NUL-padded), uint8[4] server
  (Motive) version, uint8[4] NatNet version, uint64 high-resolution clock [ticks/s] (1e9: the
  stamps below are time.monotonic_ns()), uint16 data port, uint8 multicast (0), uint8[4]
  multicast group (0.0.0.0)``.
* NAT_REQUEST_MODELDEF (4) → NAT_MODELDEF (5): ``uint32 count``, per description ``uint32 type``
  (0 = marker set), [4.1: ``uint32`` size of the description in bytes], then for a marker set
  ``name\\0, uint32 n, n × name\\0``.
* NAT_FRAMEOFDATA (7), also the answer to NAT_REQUEST_FRAMEOFDATA (6) (the newest frame): ``uint32
  frame number``; then blocks, each ``uint32 count`` [4.1: ``uint32`` size of the entries in
  bytes] and the entries: marker sets (``name\\0, uint32 n, n × float32[3]`` [m], in the
  description's order; a missing marker at 0, 0, 0), unlabelled ("other") markers
  (``float32[3]``), rigid bodies (none), skeletons (none), [4.1: assets (none)], labelled markers
  (``uint32 id, float32[3] position [m], float32 size [m], int16 flags, float32 residual [m]``;
  id = asset id << 16 | member; the set is asset 1 and its markers members 1, 2, ... in the
  description's order; flags 0x01 occluded, 0x02 point-cloud solved, 0x08 has a model, 0x10
  unlabelled, whose ids are 1, 2, ... with asset 0), force plates (none), devices (none); then
  ``uint32 timecode, uint32 subframe, float64 timestamp [s]`` (the recording's time), ``uint64``
  mid-exposure, received and transmit stamps (time.monotonic_ns() at sending), [4.1: ``uint32``
  precision seconds and fraction (0)], ``int16 flags`` (0), ``int32`` end of data (0).
* NAT_REQUEST (2) → NAT_RESPONSE (3): "FrameRate" gets ``float32`` the recording's rate [Hz];
  any other command, or any other message id, gets NAT_UNRECOGNIZED_REQUEST (100).
* NAT_DISCONNECT (9) from the client: removes it.
"""

from __future__ import annotations

import re
import struct
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError

Array = npt.NDArray[np.float64]

COMMAND_PORT = 1510
"""Motive's default command port."""
DATA_PORT = 1511
"""Motive's default data port."""
URL_FORM = "natnet://HOST[:COMMAND_PORT][?data=DATA_PORT], e.g. natnet://127.0.0.1 (ports 1510 and 1511 by default)"
_URL = re.compile(r"natnet://(?P<host>[^:/?#\[\]@\s]+)(?::(?P<port>[0-9]{1,5}))?/?(?:\?(?P<query>[^#]*))?")

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

NATNET_VERSIONS = {(4, 1): (3, 1, 0, 0), (3, 1): (2, 3, 0, 0)}
"""The NatNet versions served, each with the Motive version it comes with."""
APPLICATION_NAME = "artic-est simulated Motive"
CLOCK_HZ = 1_000_000_000
"""Ticks per second of the frame stamps (time.monotonic_ns())."""
MAX_PAYLOAD = 65503
"""Largest NatNet payload that fits one UDP datagram with its 4-byte header [bytes]."""
OCCLUDED_FLAG = 0x01
"""Labelled-marker flag: occluded (Motive's model-filled positions carry it too)."""

HEADER = struct.Struct("<HH")
LABELLED = np.dtype([("id", "<u4"), ("pos", "<f4", (3,)), ("size", "<f4"), ("flags", "<i2"), ("residual", "<f4")])
"""One labelled marker on the wire: 26 bytes, packed."""
SUFFIX_3 = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp [s], three stamps [ticks]
TAIL = struct.Struct("<hi")  # frame flags, end of data


class NatNetAddress(NamedTuple):
    """A NatNet server's address.

    Attributes:
        host: Host name or IPv4 address.
        command_port: UDP port of the commands (0 = any free port, for a server).
        data_port: UDP port the server streams from (0 = any free port, for a server).
    """

    host: str
    command_port: int
    data_port: int

    @property
    def url(self) -> str:
        """The address as 'natnet://HOST:COMMAND_PORT?data=DATA_PORT'."""
        return f"natnet://{self.host}:{self.command_port}?data={self.data_port}"


def parse_natnet_url(url: str) -> NatNetAddress:
    """The address of 'natnet://HOST[:COMMAND_PORT][?data=DATA_PORT]', or a one-line MarkerDataError naming `url`."""

    def bad(reason: str = "") -> MarkerDataError:
        return MarkerDataError(f"url: {url!r} is not a NatNet address{reason}; write {URL_FORM}")

    match = _URL.fullmatch(url.strip())
    if match is None:
        raise bad(" (IPv4 or a host name, no IPv6)" if url.startswith("natnet://[") else "")
    command_port, data_port = int(match["port"] or COMMAND_PORT), DATA_PORT
    for item in filter(None, (match["query"] or "").split("&")):
        key, _, value = item.partition("=")
        if key != "data" or not re.fullmatch("[0-9]{1,5}", value):
            raise bad(f" (option {item!r}: the only one is data=PORT)")
        data_port = int(value)
    if command_port > 65535 or data_port > 65535:
        raise bad(" (a port is above 65535)")
    return NatNetAddress(match["host"], command_port, data_port)


def encode_packet(message_id: int, payload: bytes = b"") -> bytes:
    """A NatNet packet: the 4-byte header (message id, payload size) then the payload."""
    return HEADER.pack(message_id, len(payload)) + payload


def _block(count: int, body: bytes, sized: bool) -> bytes:
    """One counted block of a frame or of the model definitions; NatNet 4.1 adds its size in bytes."""
    return struct.pack("<II", count, len(body)) + body if sized else struct.pack("<I", count) + body


def check_version(version: tuple[int, int]) -> tuple[int, int]:
    """`version` as (major, minor) if it is one of NATNET_VERSIONS, else a MarkerDataError listing them."""
    version = (int(version[0]), int(version[1]))
    if version not in NATNET_VERSIONS:
        raise MarkerDataError(f"natnet_version: {version} is not served; give one of {sorted(NATNET_VERSIONS)}")
    return version


def encode_server_info(data_port: int, version: tuple[int, int] = (4, 1), name: str = APPLICATION_NAME) -> bytes:
    """The NAT_SERVERINFO packet (layout in the module doc)."""
    version = check_version(version)
    payload = name.encode("utf-8")[:255].ljust(256, b"\0") + bytes(NATNET_VERSIONS[version]) + bytes((*version, 0, 0))
    return encode_packet(NAT_SERVERINFO, payload + struct.pack("<QHB4s", CLOCK_HZ, data_port, 0, bytes(4)))


def encode_model_definitions(marker_sets: dict[str, list[str]], version: tuple[int, int] = (4, 1)) -> bytes:
    """The NAT_MODELDEF packet describing `marker_sets` ({set name: marker names in order})."""
    sized = check_version(version) >= (4, 1)
    body = b""
    for name, markers in marker_sets.items():
        description = name.encode() + b"\0" + struct.pack("<I", len(markers)) + b"".join(m.encode() + b"\0" for m in markers)
        body += struct.pack("<I", 0) + (struct.pack("<I", len(description)) if sized else b"") + description
    return encode_packet(NAT_MODELDEF, struct.pack("<I", len(marker_sets)) + body)


def encode_frame(
    frame_number: int,
    timestamp: float,
    marker_sets: dict[str, Array],
    labelled: np.ndarray,
    unlabelled: Array,
    version: tuple[int, int] = (4, 1),
    stamp: int = 0,
) -> bytes:
    """A NAT_FRAMEOFDATA packet (layout in the module doc).

    Args:
        frame_number: The frame's number (uint32).
        timestamp: The frame's time [s].
        marker_sets: {set name: positions (n, 3) [m]}, in the description's order; NaN is sent as 0, 0, 0.
        labelled: The labelled-marker list, an array of dtype `LABELLED`.
        unlabelled: The legacy unlabelled ("other") markers (K, 3) [m].
        version: The NatNet version (major, minor).
        stamp: The mid-exposure, received and transmit stamps [ticks of CLOCK_HZ].
    """
    sized = check_version(version) >= (4, 1)
    sets = b"".join(
        name.encode() + b"\0" + struct.pack("<I", len(p)) + np.nan_to_num(p, nan=0.0).astype("<f4").tobytes()
        for name, p in marker_sets.items()
    )
    empty = _block(0, b"", sized)
    payload = b"".join(
        (
            struct.pack("<I", frame_number & 0xFFFFFFFF),
            _block(len(marker_sets), sets, sized),
            _block(len(unlabelled), np.asarray(unlabelled, dtype="<f4").tobytes(), sized),
            empty,  # rigid bodies
            empty,  # skeletons
            empty if sized else b"",  # assets (4.1)
            _block(len(labelled), np.asarray(labelled, dtype=LABELLED).tobytes(), sized),
            empty,  # force plates
            empty,  # devices
            SUFFIX_3.pack(0, 0, float(timestamp), stamp, stamp, stamp),
            struct.pack("<II", 0, 0) if version >= (4, 0) else b"",  # precision timestamp (4.x)
            TAIL.pack(0, 0),
        )
    )
    if len(payload) > MAX_PAYLOAD:
        raise MarkerDataError(f"NatNet frame {frame_number}: {len(payload)} bytes do not fit one packet ({MAX_PAYLOAD}); stream fewer")
    return encode_packet(NAT_FRAMEOFDATA, payload)
