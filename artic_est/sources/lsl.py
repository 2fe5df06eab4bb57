"""Lab Streaming Layer (LSL) in and out: marker streams from the vendors' apps, estimates published back.

`LslSource` (``--source lsl://name=NAME`` or ``lsl://type=TYPE``; a name matches exactly, a type in
any case, since Qualisys writes "Mocap" and the XDF spec "MoCap") resolves an LSL stream and yields
its samples as marker frames. The channels are mapped to the model's markers by the stream's XML
description, the XDF MoCap meta-data convention that the Qualisys, PhaseSpace and OptiTrack LSL
apps follow (one float32 channel per coordinate)::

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

Times are LSL timestamps mapped onto this machine's clock: the sender's capture time plus the
inlet's `time_correction()` (LSL's clock offset, measured when the source opens and refreshed every
second), so they are in the seconds of `pylsl.local_clock()` on this machine (monotonic, shared by
every process here; not zero at the first frame). `LslPublisher` stamps each estimate with its time,
so a tracker reading from LSL publishes in the same clock.

`LslPublisher` (``--publish lsl://name=NAME``) is an outlet of one float64 sample per estimate, the
angle CSV's columns without ``time`` (`artic_est.io.angle_columns`), each channel described by
``desc/channels/channel`` with ``label``, ``unit`` (rad, m or none) and ``type`` (JointAngle,
JointPosition, PositionX/Y/Z and OrientationA..D for a floating base's pose, Std, NIS, Count).
`stream_lsl` sends a recording the way the vendors do (float32, the convention above), for
``artic-est simulate --stream lsl://name=NAME`` and tests.

Discovery: liblsl multicasts its queries to the whole site by default. To keep them on this machine,
point the ``LSLAPICFG`` environment variable, before the first use of pylsl, at a file holding::

    [multicast]
    ResolveScope = machine
    [lab]
    KnownPeers = {127.0.0.1}

(``ResolveScope`` is a [multicast] key and ``KnownPeers`` a [lab] one in liblsl's config; keys in
other sections are ignored silently.) Across machines, leave the default or list the sender's host in
``KnownPeers``.
"""

from __future__ import annotations

import math
import sys
import threading
import time as wallclock
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import MarkerData, check_idle_timeout, label_columns

if TYPE_CHECKING:  # only named in annotations: the model and the filter load Pinocchio
    from ..ekf import Estimate
    from ..model import MarkerModel

Array = npt.NDArray[np.float64]

POLL_S = 0.05
"""Longest wait in one pull [s]: how often a waiting source checks its stop event."""
CHUNK = 256
"""Samples pulled at most per call."""
INLET_BUFFER_S = 30
"""What the inlet keeps while the consumer is busy [s of the stream's nominal rate, or x100 samples]."""
RESOLVE_POLL_S = 0.02
"""How often the resolver's results are read while looking for a stream [s]."""
CORRECTION_REFRESH_S = 1.0
"""How often the clock offset is re-read from the inlet (liblsl updates it every 2 s) [s]."""
URL_FORM = "lsl://name=NAME or lsl://type=TYPE, e.g. lsl://name=Qualisys"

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


def parse_lsl_url(url: str, what: str = "--source") -> tuple[str, str]:
    """(key, value) of 'lsl://name=NAME' or 'lsl://type=TYPE', or a one-line MarkerDataError."""
    prefix = "lsl://"
    key, sep, value = url[len(prefix) :].partition("=") if url.startswith(prefix) else ("", "", "")
    if key not in ("name", "type") or not sep or not value:
        raise MarkerDataError(f"{what}: {url!r} is not an LSL stream; write {URL_FORM}")
    return key, value


def _import_pylsl(what: str, url: str) -> ModuleType:
    """pylsl, or a one-line MarkerDataError when it or its liblsl is missing."""
    try:
        import pylsl
    except ImportError:
        raise MarkerDataError(f"{what} {url}: needs the pylsl package; pip install 'artic-est[live]'") from None
    except (RuntimeError, OSError) as error:  # pylsl is there but cannot load liblsl
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise MarkerDataError(f"{what} {url}: needs the pylsl package with its liblsl ({reason}); pip install 'artic-est[live]'") from None
    return pylsl


def unit_size(unit: str, where: str) -> float:
    """Size in [m] of one `unit` (LENGTH_UNITS); `where` names the channel for the error."""
    size = LENGTH_UNITS.get(unit.strip().lower())
    if size is None:
        raise MarkerDataError(f"{where}: unit {unit!r} is not a length unit; write meters, millimeters or centimeters (m, mm, cm)")
    return size


# the channel layout -----------------------------------------------------------------------------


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


def channel_layout(xml: str, channel_count: int, where: str = "--source") -> ChannelLayout | None:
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


# the source ---------------------------------------------------------------------------------------


def _resolve(pylsl: ModuleType, key: str, value: str, timeout: float, stop: threading.Event) -> list[Any]:
    """The streams with key=value found within `timeout` [s] (or until `stop`), a short look after the first.

    A ContinuousResolver polled every 20 ms: pylsl.resolve_byprop overruns its timeout by liblsl's
    UnicastMaxRTT (5 s) about every other call when nothing answers. A type matches in any case
    (an XPath predicate); a name exactly.
    """
    if key == "type" and not ("'" in value and '"' in value):  # types match in any case: Qualisys writes "Mocap"
        quote = '"' if "'" in value else "'"
        predicate = f"translate(type,'ABCDEFGHIJKLMNOPQRSTUVWXYZ','abcdefghijklmnopqrstuvwxyz')={quote}{value.lower()}{quote}"
        resolver = pylsl.ContinuousResolver(pred=predicate, forget_after=max(timeout, 5.0))
    else:
        resolver = pylsl.ContinuousResolver(prop=key, value=value, forget_after=max(timeout, 5.0))
    try:
        end = wallclock.monotonic() + timeout
        found: list[Any] = []
        while not found and not stop.is_set() and wallclock.monotonic() < end:
            wallclock.sleep(RESOLVE_POLL_S)
            found = resolver.results()
        if found:  # let the other answers to the same wave come in: a duplicate name is worth a notice
            wallclock.sleep(RESOLVE_POLL_S)
            found = resolver.results() or found
        return list(found)
    finally:
        del resolver  # pylsl destroys the resolver with the object (about 20 ms)


@dataclass
class LslCounts:
    """What an LslSource saw (mutable counters).

    Attributes:
        received: Samples accepted and yielded.
        late: Samples skipped for a timestamp before the newest accepted one.
        malformed: Samples skipped for a non-finite timestamp or an infinite coordinate.
    """

    received: int = 0
    late: int = 0
    malformed: int = 0

    @property
    def skipped(self) -> int:
        """Samples that arrived but were not used: late + malformed."""
        return self.late + self.malformed

    def summary(self) -> str:
        """One line: received, late, malformed."""
        return f"received {self.received}, late {self.late}, malformed {self.malformed}"


_NUMERIC_FORMATS = {1: np.float32, 2: np.float64, 4: np.int32, 5: np.int16, 6: np.int8, 7: np.int64}
"""LSL channel formats (pylsl.cf_*) of numbers, and their dtype."""


class LslSource:
    """A `MarkerSource` reading an LSL marker stream (channel layout and clock: see the module doc).

    Iterating yields (time [s], markers (M, 3) [m] in model order, NaN = missing) for each sample,
    with non-decreasing times; with `unlabelled` it yields (time [s], points (K, 3) [m]): the
    stream's visible markers in stream order, any K. It ends when `stop` is set, `seconds` have
    passed since the source opened, or no sample arrives for `timeout` seconds.

    Args:
        url: 'lsl://name=NAME' or 'lsl://type=TYPE' (the first stream found is used).
        labels: The model's marker names, in model order.
        timeout: Idle time that ends the stream [s].
        seconds: End the stream this long after opening [s]; None = no limit.
        stop: Ends the stream when set (checked at least every 50 ms).
        resolve_timeout: How long to look for the stream [s].
        order: "xml" maps channels by the stream's XML; "model" takes 3 × M channels as x, y, z per
            marker in model order (a stream without the XML; units from the XML if it has them).
        unlabelled: Ignore the labels: yield every visible point.

    Attributes:
        labels: The model's marker names.
        rate: The stream's nominal rate [Hz]; 0 for an irregular stream.
        url: The url given.
        counts: LslCounts, updated as samples arrive.
        last_receive_s: time.perf_counter() when the pull that brought the newest sample returned [s].
        labelled: False with `unlabelled`.
        time_correction: The clock offset added to the sender's timestamps [s].
        description: One line naming the stream (name, type, channels, rate, host, source_id).
    """

    def __init__(
        self,
        url: str,
        labels: Sequence[str],
        timeout: float = 10.0,
        seconds: float | None = None,
        stop: threading.Event | None = None,
        resolve_timeout: float = 5.0,
        order: str = "xml",
        unlabelled: bool = False,
    ) -> None:
        what = "--source"
        key, value = parse_lsl_url(url, what)
        check_idle_timeout(timeout)
        if not resolve_timeout > 0:
            raise MarkerDataError(f"--resolve-timeout: {resolve_timeout} s is not > 0; give how long to look for the stream in s")
        if order not in ("xml", "model"):
            raise MarkerDataError(f"--lsl-order: {order!r} is not a channel order; write xml or model")
        pylsl = _import_pylsl(what, url)
        self._pylsl = pylsl
        self.url = url
        self.labels: tuple[str, ...] = tuple(labels)
        self.labelled = not unlabelled
        self.timeout = float(timeout)
        self.seconds = seconds
        self.stop = stop if stop is not None else threading.Event()
        self.counts = LslCounts()
        self.last_receive_s = math.nan
        where = f"{what} {url}"

        found = _resolve(pylsl, key, value, float(resolve_timeout), self.stop)
        if not found and self.stop.is_set():
            raise MarkerDataError(f"{where}: stopped while looking for the stream")
        if not found:
            raise MarkerDataError(
                f"{where}: no LSL stream with {key}={value} found in {resolve_timeout:g} s; "
                "check the sender is running, or --resolve-timeout"
            )
        if len(found) > 1:
            hosts = ", ".join(f"{s.hostname()} ({s.source_id() or s.uid()})" for s in found)
            print(f"notice: {where}: {len(found)} streams with {key}={value}: {hosts}; using the first", file=sys.stderr)
        info = found[0]
        dtype = _NUMERIC_FORMATS.get(info.channel_format())
        if dtype is None:
            raise MarkerDataError(
                f"{where}: the stream's channels are not numbers (channel format {info.channel_format()}); pick a marker stream"
            )
        self._inlet = pylsl.StreamInlet(info, max_buflen=INLET_BUFFER_S, recover=True)
        try:
            full = self._inlet.info(float(resolve_timeout))  # the resolver's info has no desc
            self._inlet.open_stream(float(resolve_timeout))
        except pylsl.util.TimeoutError:
            self.close()
            raise MarkerDataError(
                f"{where}: the stream was found but did not answer in {resolve_timeout:g} s; check the sender, or --resolve-timeout"
            ) from None
        self.rate = float(full.nominal_srate())
        n_channels = int(full.channel_count())
        self.description = (
            f"LSL stream {full.name()!r} (type {full.type()!r}, {n_channels} channels, "
            f"{f'{self.rate:g} Hz' if self.rate > 0 else 'irregular'}) from {full.hostname()}, source_id {full.source_id()!r}"
        )
        try:
            self._gather, self._n_points = self._mapping(full.as_xml(), n_channels, order, where)
        except MarkerDataError:
            self.close()
            raise
        self._buffer = np.empty((CHUNK, n_channels), dtype=dtype)
        try:  # the first estimate takes about 0.6 s of probes; later reads are cached (liblsl refreshes them)
            self.time_correction = float(self._inlet.time_correction(max(float(resolve_timeout), 1.0)))
        except (pylsl.util.TimeoutError, pylsl.util.LostError):
            self.time_correction = 0.0
            print(f"warning: {where}: no clock offset from the sender yet; taking its timestamps as this machine's", file=sys.stderr)
        self._opened = wallclock.monotonic()

    def _mapping(self, xml: str, n_channels: int, order: str, where: str) -> tuple[_Gather, int]:
        """The gather of the output points, and their count (M, or the stream's point count if unlabelled)."""
        layout = channel_layout(xml, n_channels, where) if order == "xml" else None
        if layout is None and (order == "model" or not self.labelled):
            m = len(self.labels) if self.labelled else n_channels // 3
            if n_channels != 3 * m or m == 0:
                if self.labelled:
                    raise MarkerDataError(
                        f"{where}: --lsl-order model needs exactly 3 × {m} = {3 * m} channels (x, y, z per model marker); "
                        f"the stream has {n_channels}"
                    )
                raise MarkerDataError(f"{where}: the stream's {n_channels} channels name no markers and are not x, y, z triples")
            sizes = _channel_units(xml, n_channels, where)
            return _gather(np.arange(3 * m), sizes, np.full(m, -1)), m
        if layout is None:
            raise MarkerDataError(
                f"{where}: the stream's {n_channels} channels name no markers (no desc/channels/channel with marker and "
                "type PositionX/Y/Z, no labels like m1_X); add them to the sender's XML, or pass --lsl-order model "
                "to read x, y, z per marker in the model's order"
            )
        complete = layout.complete()
        if not self.labelled:
            keep = np.flatnonzero(complete)
            if len(keep) < len(complete):
                dropped = [layout.markers[j] for j in np.flatnonzero(~complete)]
                print(f"notice: {where}: ignoring markers without all of x, y, z: {dropped}", file=sys.stderr)
            return _gather(layout.channels[keep], layout.scale[keep], layout.confidence[keep]), len(keep)
        rows = label_columns(layout.markers, self.labels, where, "stream")
        for name, j in zip(self.labels, rows):
            axes = layout.channels[j]
            if j >= 0 and np.any(axes < 0):
                have = "".join(a for a, c in zip(_AXIS_NAMES, axes) if c >= 0)
                lacks = "".join(a for a, c in zip(_AXIS_NAMES, axes) if c < 0)
                raise MarkerDataError(
                    f"{where}: marker {name!r} has channels for {have} but none for {lacks}; "
                    "describe all of PositionX, PositionY, PositionZ"
                )
        columns = np.array([layout.channels[j] if j >= 0 else [-1, -1, -1] for j in rows], dtype=np.intp)
        scale = np.array([layout.scale[j] if j >= 0 else [1.0, 1.0, 1.0] for j in rows])
        confidence = np.array([layout.confidence[j] if j >= 0 else -1 for j in rows], dtype=np.intp)
        return _gather(columns, scale, confidence), len(self.labels)

    def close(self) -> None:
        """Close the inlet (the sender sees one consumer less)."""
        inlet, self._inlet = getattr(self, "_inlet", None), None
        if inlet is not None:
            inlet.close_stream()

    def __enter__(self) -> LslSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _frames(self, samples: np.ndarray) -> tuple[Array, npt.NDArray[np.bool_]]:
        """Points (n, K, 3) [m] of n samples, NaN = missing, and which samples hold an infinite coordinate (n,)."""
        g = self._gather
        n = len(samples)
        frames = (samples[:, g.columns] * g.scale).reshape(n, self._n_points, 3)
        missing = np.asarray(np.isnan(frames).any(axis=2))  # (n, K): a marker with any NaN coordinate is missing
        if len(g.confidence_columns):
            missing[:, g.confidence_markers] |= ~(samples[:, g.confidence_columns] > 0)
        if missing.any():
            frames[missing] = np.nan
        return frames, np.asarray(np.isinf(frames).any(axis=(1, 2)))

    def __iter__(self) -> Iterator[tuple[float, Array]]:
        if self._inlet is None:
            raise MarkerDataError(f"--source {self.url}: the source is closed; open a new LslSource")
        inlet, buffer, counts, util = self._inlet, self._buffer, self.counts, self._pylsl.util
        clock, perf = wallclock.monotonic, wallclock.perf_counter
        deadline = math.inf if self.seconds is None else self._opened + self.seconds
        idle_since = next_correction = clock()
        correction, newest = self.time_correction, -math.inf
        while not self.stop.is_set():
            now = clock()
            if now >= deadline:
                return
            if now >= next_correction:  # cached by liblsl: no wait
                next_correction = now + CORRECTION_REFRESH_S
                try:
                    correction = self.time_correction = float(inlet.time_correction(0.0))
                except (util.TimeoutError, util.LostError):
                    pass  # the sender is gone or recovering: keep the last offset
            try:
                _, stamps = inlet.pull_chunk(
                    timeout=min(POLL_S, max(deadline - now, 0.0)), max_samples=CHUNK, dest_obj=buffer, min_samples=1
                )
            except util.LostError:
                return  # not recoverable (a stream without source_id): it ended
            n = len(stamps)
            if n == 0:
                if clock() - idle_since >= self.timeout:
                    return
                continue
            self.last_receive_s = perf()
            idle_since = clock()
            if idle_since >= deadline:
                return
            frames, infinite = self._frames(buffer[:n])
            for k in range(n):
                t = stamps[k] + correction
                if infinite[k] or not math.isfinite(t):
                    counts.malformed += 1
                    continue
                if t < newest:
                    counts.late += 1
                    continue
                newest = t
                counts.received += 1
                if self.labelled:
                    yield t, frames[k]
                else:
                    points = frames[k]
                    yield t, points[~np.isnan(points[:, 0])]
                if self.stop.is_set():
                    return


# the sender ---------------------------------------------------------------------------------------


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
    key, name = parse_lsl_url(url, "--stream")
    if key != "name":
        raise MarkerDataError(f"--stream: {url!r} names no stream; write lsl://name=NAME")
    size = unit_size(unit, "--stream")
    pylsl = _import_pylsl("--stream", url)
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


# the publisher ------------------------------------------------------------------------------------


def _estimate_table(model: MarkerModel) -> tuple[list[str], list[str], list[str], dict[str, npt.NDArray[np.intp]]]:
    """Channel names, units and types of the angle CSV's columns without time, and where each comes from.

    Returns:
        names, units, types (one per channel) and index arrays: "q_cols"/"q" (a q coordinate),
        "angle_cols"/"angle" (arctan2(q[i + 1], q[i]) of a 2-coordinate joint), "std_cols"/"std"
        (a q_std coordinate); nis and markers_used are the last two channels.
    """
    pm = model.pin_model
    names: list[str] = []
    units: list[str] = []
    types: list[str] = []
    index: dict[str, list[int]] = {key: [] for key in ("q_cols", "q", "angle_cols", "angle", "std_cols", "std")}

    def add(name: str, unit: str, kind: str, source: str, i: int) -> None:
        index[f"{source}_cols"].append(len(names))
        index[source].append(i)
        names.append(name)
        units.append(unit)
        types.append(kind)

    for name in model.joint_names:
        joint = pm.joints[pm.getJointId(name)]
        prismatic = model.config.urdf_info.joints[name].type == "prismatic"
        unit = "m" if prismatic else "rad"
        add(name, unit, "JointPosition" if prismatic else "JointAngle", "angle" if joint.nq == 2 else "q", joint.idx_q)
        add(f"{name}_std", unit, "Std", "std", joint.idx_v)
    if model.floating:
        from ..io import BASE_POSE_COLUMNS, BASE_STD_COLUMNS

        pose_types = ("PositionX", "PositionY", "PositionZ", "OrientationB", "OrientationC", "OrientationD", "OrientationA")
        for i, (name, kind) in enumerate(zip(BASE_POSE_COLUMNS, pose_types)):
            add(name, "m" if i < 3 else "none", kind, "q", i)
        for i, name in enumerate(BASE_STD_COLUMNS):
            add(name, "m" if i < 3 else "rad", "Std", "std", i)
    names += ["nis", "markers_used"]
    units += ["none", "none"]
    types += ["NIS", "Count"]
    return names, units, types, {key: np.array(value, dtype=np.intp) for key, value in index.items()}


def estimate_channel_names(model: MarkerModel) -> list[str]:
    """The angle CSV's column names without time (`artic_est.io.angle_columns`), as read from it."""
    from ..io import angle_columns
    from ..tracking import Track

    nv, m = model.nv, model.n_markers
    q = model.neutral()[None, :]
    one = Track(
        time=np.zeros(1), q=q, qd=np.zeros((1, nv)), qdd=np.zeros((1, nv)), q_std=np.zeros((1, nv)), nis=np.zeros(1),
        dof=np.zeros(1, dtype=np.int64), used=np.zeros((1, m), bool), gated=np.zeros((1, m), bool), q_cov=np.zeros((1, nv, nv)),
    )  # fmt: skip
    return [name for name in angle_columns(model, one) if name != "time"]


class LslPublisher:
    """An LSL outlet of one float64 sample per estimate: the angle CSV's columns (module doc).

    `send` fills a preallocated row and pushes it timestamped with the estimate's time (+
    `time_offset`); liblsl queues it for every consumer without blocking.

    Args:
        url: 'lsl://name=NAME'.
        model: The tracked model (the columns are its joints', as in the angle CSV).
        rate: Nominal rate [Hz] (the source's); 0 = irregular.
        time_offset: Added to each estimate's time [s]: 0 when the times are LSL's (an LslSource);
            e.g. pylsl.local_clock() - t0 for a source whose times start at t0. A timestamp of
            exactly 0 would mean "now" to liblsl.
        source_id: The stream's source_id; default 'artic-est-NAME'.

    Attributes:
        names: The channel labels (the CSV's columns without time).
        sent: Estimates pushed.
    """

    def __init__(self, url: str, model: MarkerModel, rate: float = 0.0, time_offset: float = 0.0, source_id: str | None = None) -> None:
        key, name = parse_lsl_url(url, "--publish")
        if key != "name":
            raise MarkerDataError(f"--publish: {url!r} names no stream; write lsl://name=NAME")
        if not (math.isfinite(rate) and rate >= 0):
            raise MarkerDataError(f"--publish: rate {rate!r} Hz is not >= 0; give the source's rate, or 0 for irregular")
        pylsl = _import_pylsl("--publish", url)
        names, units, types, index = _estimate_table(model)
        expected = estimate_channel_names(model)
        if names != expected:  # a guard: the table above must follow angle_columns
            raise RuntimeError(f"LslPublisher channels {names} differ from the angle CSV's {expected}")
        self.url = url
        self.names: tuple[str, ...] = tuple(names)
        self.time_offset = float(time_offset)
        self.sent = 0
        self._index = index
        self._row = np.zeros((1, len(names)))
        info = pylsl.StreamInfo(name, "JointAngles", len(names), float(rate), pylsl.cf_double64, source_id or f"artic-est-{name}")
        channels = info.desc().append_child("channels")
        for label, unit, kind in zip(names, units, types):
            channels.append_child("channel").append_child_value("label", label).append_child_value("unit", unit).append_child_value(
                "type", kind
            )
        info.desc().append_child("acquisition").append_child_value("manufacturer", "artic-est").append_child_value("model", "JerkEKF")
        self._outlet: Any = pylsl.StreamOutlet(info)

    def send(self, estimate: Estimate) -> None:
        """Push an `ekf.Estimate` (time, q, q_std, nis, used) as one sample stamped time + time_offset."""
        row, index = self._row[0], self._index
        q = estimate.q
        row[index["q_cols"]] = q[index["q"]]
        if len(index["angle"]):
            row[index["angle_cols"]] = np.arctan2(q[index["angle"] + 1], q[index["angle"]])
        row[index["std_cols"]] = estimate.q_std[index["std"]]
        row[-2] = estimate.nis
        row[-1] = np.count_nonzero(estimate.used)
        self._outlet.push_chunk(self._row, estimate.time + self.time_offset)
        self.sent += 1

    def have_consumers(self) -> bool:
        """True while an inlet is connected."""
        return bool(self._outlet is not None and self._outlet.have_consumers())

    def close(self) -> None:
        """Destroy the outlet (its consumers lose the stream)."""
        self._outlet = None

    def __enter__(self) -> LslPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
