"""The NatNet protocol pieces (sources/natnet_protocol.py): the address, the packet header, the versions served."""

from __future__ import annotations

import struct

import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources.natnet_protocol import (
    NAT_MODELDEF,
    NAT_SERVERINFO,
    NATNET_VERSIONS,
    check_version,
    encode_model_definitions,
    encode_packet,
    encode_server_info,
    parse_natnet_url,
)


@pytest.mark.parametrize(
    "url",
    ["127.0.0.1", "natnet://", "natnet://127.0.0.1:99999", "natnet://127.0.0.1:port", "natnet://127.0.0.1?rate=1",
     "natnet://127.0.0.1?data=x", "natnet://[::1]", "udp://127.0.0.1:1510"],
)  # fmt: skip
def test_bad_urls_are_one_line_errors(url: str) -> None:
    with pytest.raises(MarkerDataError, match=r"^url: .* is not a NatNet address.*; write natnet://HOST\[:COMMAND_PORT\]"):
        parse_natnet_url(url)


def test_url_defaults_and_options() -> None:
    assert parse_natnet_url("natnet://127.0.0.1") == ("127.0.0.1", 1510, 1511)
    assert parse_natnet_url("natnet://motive.local:1610?data=1611").url == "natnet://motive.local:1610?data=1611"


def test_a_packet_is_its_id_and_payload_size_then_the_payload() -> None:
    assert encode_packet(7, b"abc") == struct.pack("<HH", 7, 3) + b"abc"
    info = encode_server_info(1511, (3, 1), name="x")
    assert struct.unpack_from("<HH", info) == (NAT_SERVERINFO, len(info) - 4)
    assert info[4:6] == b"x\0" and info[4 + 256 + 4 : 4 + 256 + 6] == bytes((3, 1))


def test_only_the_served_versions_are_accepted() -> None:
    for version in NATNET_VERSIONS:
        assert check_version(version) == version
    with pytest.raises(MarkerDataError, match=r"^natnet_version: \(2, 0\) is not served; give one of \["):
        check_version((2, 0))


def test_natnet_4_1_sizes_each_marker_set_description() -> None:
    """The model definitions of 4.1 carry each description's size; 3.1's do not: 4 bytes more per set."""
    sets = {"Hand": ["a", "b"], "Arm": ["c"]}
    new, old = encode_model_definitions(sets, (4, 1)), encode_model_definitions(sets, (3, 1))
    assert struct.unpack_from("<HHI", new)[::2] == (NAT_MODELDEF, 2)
    assert len(new) - len(old) == 4 * len(sets)
