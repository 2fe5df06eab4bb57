"""The NatNet client's marker mapping (sources/natnet_markers.py), on packets of ours read by natnet's own parser."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources.natnet_markers import MarkerMap, frame_points
from artic_est.sources.natnet_protocol import LABELLED, encode_frame, encode_model_definitions

from conftest import assert_close

natnet = pytest.importorskip("natnet")  # the live extra: its parser reads the packets


def _parsed(packet: bytes, kind, version=(4, 1)):
    """A packet of ours read by natnet's own parser."""
    return kind.read_from_buffer(natnet.PacketBuffer(packet[4:]), natnet.Version(*version))


def test_marker_names_match_with_or_without_their_set_prefix_and_flags_win() -> None:
    """'Hand:a', 'Hand_b' and 'c' all match; an occluded flag makes NaN even at a real position; 0, 0, 0 is missing."""
    definitions = _parsed(encode_model_definitions({"Hand": ["Hand:a", "Hand_b", "c", "d"]}), natnet.DataDescriptions)
    marker_map = MarkerMap.build(definitions, ["c", "b", "a", "d"])
    assert marker_map.missing == () and marker_map.extra == ()
    positions = np.array([[1.0, 2, 3], [4, 5, 6], [7, 8, 9], [0, 0, 0]])
    labelled = np.zeros(2, dtype=LABELLED)
    labelled["id"] = [(1 << 16) | 2, (1 << 16) | 1]  # b occluded (model-filled at its position), a visible
    labelled["pos"] = positions[[1, 0]]
    labelled["flags"] = [0x01 | 0x04 | 0x08, 0x02 | 0x08]
    frame = _parsed(encode_frame(5, 0.5, {"Hand": positions}, labelled, np.array([[0.5, 0.5, 0.5]])), natnet.DataFrame)
    markers = marker_map.markers(frame)
    assert_close(markers[[0, 2]], positions[[2, 0]], atol=0)
    assert np.isnan(markers[[1, 3]]).all()
    points = frame_points(frame)  # labels ignored: visible labelled markers, then the legacy unlabelled ones
    assert_close(points, [[1.0, 2, 3], [0.5, 0.5, 0.5]], atol=0)
    with pytest.raises(MarkerDataError, match="no marker label in common"):
        MarkerMap.build(definitions, ["x", "y"])
    with pytest.raises(MarkerDataError, match="describes no marker set"):
        MarkerMap.build(_parsed(encode_model_definitions({}), natnet.DataDescriptions), ["a"])
