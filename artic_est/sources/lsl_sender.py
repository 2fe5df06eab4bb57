"""A recording sent live as an LSL MoCap stream, the way the vendors' apps send one.

`stream_lsl` pushes a recording the way the vendors do (float32 channels, the XDF MoCap convention of
`artic_est.sources.lsl_channels`), for ``artic-est simulate --stream lsl://name=NAME`` and tests.
Discovery is configured as `artic_est.sources.lsl` says (``LSLAPICFG``).
"""

from __future__ import annotations

import threading
import time as wallclock
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData
from .lsl import POLL_S, _import_pylsl, parse_lsl_url
from .lsl_channels import _AXIS_NAMES, _UNIT_NAMES, unit_size


@dataclass(frozen=True)
class LslStreamCounts:
    """What `stream_lsl` sent.

    Attributes:
        frames: Marker frames of the recording.
        sent: Frames pushed.
        consumer: A consumer was connected before the first frame.
        time_offset: LSL timestamp minus the recording's time [s] (the sender's local_clock).
    """

    frames: int
    sent: int
    consumer: bool
    time_offset: float


def _wait(stop: threading.Event | None, seconds: float, until: Any = None) -> bool:
    """Sleep up to `seconds` in POLL_S steps; True when `until()` became true (False on stop or time out)."""
    end = wallclock.monotonic() + seconds
    while True:
        if until is not None and until():
            return True
        if (stop is not None and stop.is_set()) or wallclock.monotonic() >= end:
            return False
        wallclock.sleep(min(POLL_S, max(end - wallclock.monotonic(), 0.0)))


def stream_lsl(
    url: str,
    data: MarkerData,
    realtime: bool = True,
    stop: threading.Event | None = None,
    unit: str = "millimeters",
    wait_s: float = 5.0,
    linger_s: float = 1.0,
) -> LslStreamCounts:
    """Publish a recording as an LSL MoCap stream, as the vendors' apps do, paced at its timestamps.

    float32 channels x, y, z per marker in `unit`, described by desc/channels/channel (label
    ``<marker>_X``, marker, type PositionX/Y/Z, unit) and desc/setup/markers; NaN = missing. The
    stream's nominal rate is the recording's; timestamps are this machine's pylsl.local_clock().

    Args:
        url: 'lsl://name=NAME' (the stream's name; source_id 'artic-est-NAME').
        data: The frames (markers by their labels).
        realtime: Pace frames at their timestamps; False pushes them as fast as possible.
        stop: Ends the stream early when set.
        unit: The channels' length unit (LENGTH_UNITS).
        wait_s: Wait up to this long for a consumer before the first frame [s] (then send anyway).
        linger_s: Keep the outlet this long after the last frame while a consumer is connected [s]:
            closing it at once loses the samples still in flight.
    """
    key, name = parse_lsl_url(url)
    if key != "name":
        raise MarkerDataError(f"url: {url!r} names no stream; write lsl://name=NAME")
    size = unit_size(unit, "stream_lsl")
    pylsl = _import_pylsl(url)
    n_markers = len(data.labels)
    info = pylsl.StreamInfo(name, "MoCap", 3 * n_markers, float(data.rate), pylsl.cf_float32, f"artic-est-{name}")
    channels = info.desc().append_child("channels")
    markers = info.desc().append_child("setup").append_child("markers")
    for label in data.labels:
        markers.append_child("marker").append_child_value("label", label)
        for axis in _AXIS_NAMES:
            channel = channels.append_child("channel")
            channel.append_child_value("label", f"{label}_{axis}").append_child_value("marker", label)
            channel.append_child_value("type", f"Position{axis}").append_child_value("unit", _UNIT_NAMES[size])
    info.desc().append_child("acquisition").append_child_value("manufacturer", "artic-est").append_child_value("model", "simulate")
    outlet: Any = pylsl.StreamOutlet(info)
    sent = 0
    try:
        consumer = _wait(stop, wait_s, outlet.have_consumers)
        samples = np.ascontiguousarray((data.markers / size).reshape(len(data), 3 * n_markers), dtype=np.float32)
        offset = pylsl.local_clock() - (float(data.times[0]) if len(data) else 0.0)
        stamps = data.times + offset
        for k in range(len(data)):
            if stop is not None and stop.is_set():
                break
            if realtime:
                delay = stamps[k] - pylsl.local_clock()
                if delay > 0:
                    wallclock.sleep(delay)
            outlet.push_chunk(samples[k : k + 1], float(stamps[k]))
            sent += 1
        _wait(stop, linger_s, lambda: not outlet.have_consumers())
    finally:
        outlet = None  # pylsl destroys the outlet with the object
    return LslStreamCounts(len(data), sent, consumer, offset)
