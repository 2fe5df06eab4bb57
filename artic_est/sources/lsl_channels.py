"""The channel layout of an LSL marker stream: which channel holds which marker's x, y, z, and in what unit.

The channels are mapped to the model's markers by the stream's XML description, the XDF MoCap
meta-data convention that the Qualisys, PhaseSpace and OptiTrack LSL apps follow (one float32
channel per coordinate)::

    <desc><channels>
      <channel>
        <label>m1_X</label>          channel label
        <marker>m1</marker>          the marker it belongs to
        <type>PositionX</type>       PositionX, PositionY, PositionZ (or Confidence; others are ignored)
        <unit>millimeters</unit>     meters/m, millimeters/mm, centimeters/cm (either spelling); default meters
      </channel>
      ...
    </channels></desc>

A channel without ``<marker>`` (and without ``<object>``, a rigid body's channel, which is ignored)
takes its marker and axis from a label ``<marker>_X``, ``_Y`` or ``_Z`` (any case). A stream that
names no marker either way is read only with ``order="model"`` (``--lsl-order model``): exactly 3 × M
channels, x, y, z per marker in the model's order. A ``Confidence`` channel of a marker at or below 0
makes the marker missing; NaN is missing too.

`sources.lsl.LslSource` reads streams by it; `sources.lsl_sender.stream_lsl` writes recordings in it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError

Array = npt.NDArray[np.float64]

LENGTH_UNITS = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
    "mm": 1e-3, "millimeter": 1e-3, "millimeters": 1e-3, "millimetre": 1e-3, "millimetres": 1e-3,
    "cm": 1e-2, "centimeter": 1e-2, "centimeters": 1e-2, "centimetre": 1e-2, "centimetres": 1e-2,
}  # fmt: skip
"""Channel units of a position, and their size in [m] (compared in lower case)."""
_UNIT_NAMES = {1.0: "meters", 1e-3: "millimeters", 1e-2: "centimeters"}
_AXIS_TYPES = {"positionx": 0, "positiony": 1, "positionz": 2}
_AXIS_SUFFIXES = {"_x": 0, "_y": 1, "_z": 2}
_AXIS_NAMES = "XYZ"


def unit_size(unit: str, where: str) -> float:
    """Size in [m] of one `unit` (LENGTH_UNITS); `where` names the channel for the error."""
    size = LENGTH_UNITS.get(unit.strip().lower())
    if size is None:
        raise MarkerDataError(f"{where}: unit {unit!r} is not a length unit; write meters, millimeters or centimeters (m, mm, cm)")
    return size


@dataclass(frozen=True)
class ChannelLayout:
    """Where each marker's coordinates are in an LSL sample (read from the stream's XML).

    Attributes:
        markers: The stream's marker names (P,), in the order of their first channel.
        channels: Channel index of each marker's x, y, z, shape (P, 3); -1 where the stream has none.
        scale: Size of one channel unit in [m], shape (P, 3).
        confidence: Channel of each marker's Confidence, -1 without one, shape (P,).
        described_by: "marker" when any channel names its marker (or type), else "label" (m1_X labels).
    """

    markers: tuple[str, ...]
    channels: npt.NDArray[np.intp]
    scale: Array
    confidence: npt.NDArray[np.intp]
    described_by: str

    def complete(self) -> npt.NDArray[np.bool_]:
        """Markers (P,) with all three coordinates."""
        return np.all(self.channels >= 0, axis=1)


def _text(element: Any, tag: str) -> str:
    child = element.find(tag)
    return (child.text or "").strip() if child is not None else ""


def channel_layout(xml: str, channel_count: int, where: str = "xml") -> ChannelLayout | None:
    """The markers of a stream's XML description (module doc), or None when it names none.

    Raises:
        MarkerDataError: an unknown unit, a coordinate given twice, or more channels described than the stream has.
    """
    from xml.etree import ElementTree

    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as error:
        raise MarkerDataError(f"{where}: the stream's XML description does not parse ({error})") from None
    elements = root.findall("./desc/channels/channel")
    if len(elements) > channel_count:
        raise MarkerDataError(
            f"{where}: the stream's XML describes {len(elements)} channels but it has {channel_count}; fix the sender's desc/channels"
        )
    index: dict[str, int] = {}
    channels: list[list[int]] = []
    scale: list[list[float]] = []
    confidence: list[int] = []
    by_marker = False
    for i, element in enumerate(elements):
        label, marker, kind = _text(element, "label"), _text(element, "marker"), _text(element, "type").lower()
        if marker or kind:
            by_marker = True
        if not marker and _text(element, "object"):
            continue  # a rigid body's position or orientation
        axis: int | None = None
        if kind in _AXIS_TYPES:
            axis = _AXIS_TYPES[kind]
        elif not kind and label[-2:].lower() in _AXIS_SUFFIXES:
            axis = _AXIS_SUFFIXES[label[-2:].lower()]
        elif kind != "confidence":
            continue  # orientation, velocity, anything but a position
        if not marker:
            marker = label[:-2] if label[-2:].lower() in _AXIS_SUFFIXES else label
        if not marker:
            continue
        if marker not in index:
            index[marker] = len(channels)
            channels.append([-1, -1, -1])
            scale.append([1.0, 1.0, 1.0])
            confidence.append(-1)
        j = index[marker]
        if axis is None:
            confidence[j] = i
            continue
        if channels[j][axis] >= 0:
            raise MarkerDataError(
                f"{where}: channels {channels[j][axis]} and {i} both hold {_AXIS_NAMES[axis]} of marker {marker!r}; "
                "fix the sender's desc/channels"
            )
        channels[j][axis] = i
        unit = _text(element, "unit")
        scale[j][axis] = unit_size(unit, f"{where}: the sender's channel {i} ({label or marker!r})") if unit else 1.0
    if not channels:
        return None
    return ChannelLayout(
        tuple(index),
        np.array(channels, dtype=np.intp).reshape(-1, 3),
        np.array(scale, dtype=float).reshape(-1, 3),
        np.array(confidence, dtype=np.intp),
        "marker" if by_marker else "label",
    )


def _channel_units(xml: str, channel_count: int, where: str) -> Array:
    """Size in [m] of each channel's unit (C,), 1 where the XML gives none (for order="model")."""
    from xml.etree import ElementTree

    sizes = np.ones(channel_count)
    try:
        elements = ElementTree.fromstring(xml).findall("./desc/channels/channel")
    except ElementTree.ParseError:
        return sizes
    for i, element in enumerate(elements[:channel_count]):
        unit = _text(element, "unit")
        if unit:
            sizes[i] = unit_size(unit, f"{where}: the sender's channel {i} ({_text(element, 'label')!r})")
    return sizes


@dataclass(frozen=True)
class _Gather:
    """Per-sample work: frame (n, K, 3) = sample[:, columns] * scale; confidence <= 0 -> missing."""

    columns: npt.NDArray[np.intp]  # (3K,) channel of each output coordinate (0 for an absent marker)
    scale: Array  # (3K,) [m] per channel unit; NaN for an absent marker
    confidence_columns: npt.NDArray[np.intp]  # channels of the Confidence of the markers that have one
    confidence_markers: npt.NDArray[np.intp]  # which of the K markers those are


def _gather(columns: npt.ArrayLike, scale: npt.ArrayLike, confidence: npt.ArrayLike) -> _Gather:
    columns, scale, confidence = (
        np.asarray(columns, np.intp).reshape(-1, 3),
        np.asarray(scale, float).reshape(-1, 3),
        np.asarray(confidence, np.intp),
    )
    scale = np.where(columns >= 0, scale, np.nan)
    has = np.flatnonzero(confidence >= 0)
    return _Gather(np.maximum(columns, 0).reshape(-1), scale.reshape(-1), confidence[has], has)
