"""Lab Streaming Layer (LSL) in: marker streams from the vendors' apps, read as marker frames.

`LslSource` (``--source lsl://name=NAME`` or ``lsl://type=TYPE``; a name matches exactly, a type in
any case, since Qualisys writes "Mocap" and the XDF spec "MoCap") resolves an LSL stream and yields
its samples as marker frames. The channels are mapped to the model's markers by the stream's XML
description, the XDF MoCap meta-data convention that the vendors' LSL apps follow
(`artic_est.sources.lsl_channels`).

Times are LSL timestamps mapped onto this machine's clock: the sender's capture time plus the
inlet's `time_correction()` (LSL's clock offset, measured when the source opens and refreshed every
second), so they are in the seconds of `pylsl.local_clock()` on this machine (monotonic, shared by
every process here; not zero at the first frame). `artic_est.publish.lsl.LslPublisher` stamps each
estimate with its time, so a tracker reading from LSL publishes in the same clock.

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
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import check_idle_timeout, label_columns
from .lsl_channels import _AXIS_NAMES, _channel_units, _Gather, _gather, channel_layout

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


def parse_lsl_url(url: str) -> tuple[str, str]:
    """(key, value) of 'lsl://name=NAME' or 'lsl://type=TYPE', or a one-line MarkerDataError."""
    prefix = "lsl://"
    key, sep, value = url[len(prefix) :].partition("=") if url.startswith(prefix) else ("", "", "")
    if key not in ("name", "type") or not sep or not value:
        raise MarkerDataError(f"url: {url!r} is not an LSL stream; write {URL_FORM}")
    return key, value


def _import_pylsl(url: str) -> ModuleType:
    """pylsl, or a one-line MarkerDataError when it or its liblsl is missing."""
    try:
        import pylsl
    except ImportError:
        raise MarkerDataError(f"url {url}: needs the pylsl package; pip install 'artic-est[live]'") from None
    except (RuntimeError, OSError) as error:  # pylsl is there but cannot load liblsl
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise MarkerDataError(f"url {url}: needs the pylsl package with its liblsl ({reason}); pip install 'artic-est[live]'") from None
    return pylsl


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
        key, value = parse_lsl_url(url)
        check_idle_timeout(timeout)
        if not resolve_timeout > 0:
            raise MarkerDataError(f"resolve_timeout: {resolve_timeout} s is not > 0; give how long to look for the stream in s")
        if order not in ("xml", "model"):
            raise MarkerDataError(f"order: {order!r} is not a channel order; write xml or model")
        pylsl = _import_pylsl(url)
        self._pylsl = pylsl
        self.url = url
        self.labels: tuple[str, ...] = tuple(labels)
        self.labelled = not unlabelled
        self.timeout = float(timeout)
        self.seconds = seconds
        self.stop = stop if stop is not None else threading.Event()
        self.counts = LslCounts()
        self.last_receive_s = math.nan
        where = f"url {url}"

        found = _resolve(pylsl, key, value, float(resolve_timeout), self.stop)
        if not found and self.stop.is_set():
            raise MarkerDataError(f"{where}: stopped while looking for the stream")
        if not found:
            raise MarkerDataError(
                f"{where}: no LSL stream with {key}={value} found in {resolve_timeout:g} s; "
                "check the sender is running, or give a longer `resolve_timeout`"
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
                f"{where}: the stream was found but did not answer in {resolve_timeout:g} s; "
                "check the sender, or give a longer `resolve_timeout`"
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
                        f"{where}: `order=model` needs exactly 3 × {m} = {3 * m} channels (x, y, z per model marker); "
                        f"the stream has {n_channels}"
                    )
                raise MarkerDataError(f"{where}: the stream's {n_channels} channels name no markers and are not x, y, z triples")
            sizes = _channel_units(xml, n_channels, where)
            return _gather(np.arange(3 * m), sizes, np.full(m, -1)), m
        if layout is None:
            raise MarkerDataError(
                f"{where}: the stream's {n_channels} channels name no markers (no desc/channels/channel with marker and "
                "type PositionX/Y/Z, no labels like m1_X); add them to the sender's XML, or pass `order=model` "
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
            raise MarkerDataError(f"url {self.url}: the source is closed; open a new LslSource")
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
