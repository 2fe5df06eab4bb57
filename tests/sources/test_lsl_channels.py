"""An LSL stream's channel description (sources/lsl_channels.py): the MoCap XML convention, units, confidences, and
what is refused, naming the channel. No stream, no pylsl: the XML alone."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources.lsl_channels import channel_layout, unit_size

from conftest import assert_close
from recordings import mocap_channels


def _xml(channels: list[dict[str, str]]) -> str:
    body = "".join("<channel>" + "".join(f"<{k}>{v}</{k}>" for k, v in c.items()) + "</channel>" for c in channels)
    return f"<info><desc><channels>{body}</channels></desc></info>"


def test_channel_layout_reads_the_mocap_convention() -> None:
    channels = [
        *mocap_channels(["a"], unit="mm"),
        {"label": "body_X", "object": "body", "type": "PositionX", "unit": "meters"},  # a rigid body: ignored
        {"label": "body_P", "object": "body", "type": "OrientationP", "unit": "degrees"},
        {"label": "b_conf", "marker": "b", "type": "Confidence"},
        *mocap_channels(["b"], unit="Centimetres"),
        {"label": "a_speed", "marker": "a", "type": "VelocityX", "unit": "mm/s"},  # not a position: its unit is not read
        *mocap_channels(["c"], unit=None, marker_tag=False),  # label fallback, default metres
    ]
    layout = channel_layout(_xml(channels), len(channels) + 2)
    assert layout is not None and layout.described_by == "marker"
    assert layout.markers == ("a", "b", "c")
    assert layout.channels.tolist() == [[0, 1, 2], [6, 7, 8], [10, 11, 12]]
    assert_close(layout.scale, [[1e-3] * 3, [1e-2] * 3, [1.0] * 3], atol=0)
    assert layout.confidence.tolist() == [-1, 5, -1]
    labels_only = channel_layout(_xml(mocap_channels(["m1", "M2"], unit=None, marker_tag=False)), 6)
    assert labels_only is not None and labels_only.described_by == "label" and labels_only.markers == ("m1", "M2")
    assert channel_layout(_xml([{"label": f"ch{i}"} for i in range(6)]), 6) is None
    assert channel_layout("<info><desc/></info>", 6) is None


@pytest.mark.parametrize(
    ("channels", "message"),
    [
        (mocap_channels(["a"], unit="inches"), "unit 'inches' is not a length unit"),
        (mocap_channels(["a"]) + mocap_channels(["a"])[:1], "channels 0 and 3 both hold X of marker 'a'"),
        (mocap_channels(["a", "b"]), "describes 6 channels but it has 5"),
    ],
)
def test_channel_layout_errors_name_the_channel(channels, message: str) -> None:
    with pytest.raises(MarkerDataError, match=message) as error:
        channel_layout(_xml(channels), 5 if "describes" in message else len(channels))
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(("unit", "size"), [("millimeters", 1e-3), ("MM", 1e-3), ("centimetres", 1e-2), ("meters", 1.0), ("m", 1.0)])
def test_length_units_in_any_spelling(unit: str, size: float) -> None:
    assert unit_size(unit, "stream_lsl") == size


def test_an_unknown_unit_names_where_and_the_valid_ones() -> None:
    with pytest.raises(MarkerDataError, match=r"^stream_lsl: unit 'furlongs'") as error:
        unit_size("furlongs", "stream_lsl")
    assert "\n" not in str(error.value) and "write meters, millimeters or centimeters" in str(error.value)


def test_a_marker_without_all_three_coordinates_is_incomplete() -> None:
    channels = [c for c in mocap_channels(["a", "b"], unit="m") if c["label"] != "b_Z"]
    layout = channel_layout(_xml(channels), len(channels))
    assert layout is not None and layout.markers == ("a", "b")
    assert layout.complete().tolist() == [True, False]
    assert layout.channels[0].tolist() == [0, 1, 2] and np.all(layout.channels[1, :2] == [3, 4])
