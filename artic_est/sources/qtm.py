"""Live marker frames from Qualisys Track Manager (QTM) over its real-time protocol, through `qtm-rt`.

`QtmSource("qtm://HOST[:PORT]", labels)` connects to QTM's little-endian RT port (22223 by default),
negotiates RT protocol version 1.25, reads the 3D labels and the frequency (GetParameters General
3D), and streams every frame (StreamFrames AllFrames 3D). QTM sends positions in [mm] as float32,
NaN for a label not seen in a frame, a timestamp in [µs] and a frame number; the source yields
(time [s], markers (M, 3) [m]) in the model's marker order, NaN = missing. Model markers QTM has no
label for stay NaN (a warning on stderr), labels the model does not use are ignored (a notice).
With `unlabelled=True` it streams 3DNoLabels instead: (time [s], points (K, 3) [m]), the points QTM
saw in any order and number (`last_ids` holds QTM's ids of the newest frame's points).

`QtmSource` counts and skips, never raising while it streams: malformed frames (the component
missing or truncated, a marker count that is not the number of labels, an infinite coordinate), late
ones (a frame number or timestamp not after the newest accepted); lost frames are the frame numbers
skipped between accepted frames.

Threading: qtm-rt is asyncio. The source runs its event loop in a background thread; its packet
callback decodes each frame with NumPy and puts it on a `queue.SimpleQueue`, which the iterating
thread (a plain synchronous `for t, markers in source:`) takes from. A source is iterated once: when
the iteration ends (the stream ended, `stop`, `seconds`, `timeout`, or a `break`) the source closes:
StreamFrames Stop, disconnect, the thread joined.

`artic_est.sources.qtm_server.QtmServer` is a simulated QTM that speaks the same protocol (`qtm_protocol`).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import math
import queue
import socket
import struct
import threading
import time as wallclock
import xml.etree.ElementTree as ElementTree
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import check_idle_timeout, label_columns
from .qtm_protocol import COMPONENT_HEADER, LABELLED_ROW, MARKER_COUNT, RT_VERSION, UNLABELLED_ROW, parse_qtm_url

Array = npt.NDArray[np.float64]

POLL_S = 0.05
"""How often a waiting iteration checks `stop`, `seconds` and `timeout` [s]."""
END_EVENTS = frozenset({"EventConnectionClosed", "EventCaptureStopped", "EventRTfromFileStopped", "EventQTMShuttingDown"})
"""QTM events that end the stream: the measurement (or RT from file) stopped, or QTM is closing."""


@dataclass
class QtmCounts:
    """What a QtmSource saw (mutable counters).

    Attributes:
        received: Frames accepted and yielded.
        lost: Frame numbers skipped between accepted frames.
        late: Frames skipped for a frame number or timestamp not after the newest accepted.
        malformed: Data packets skipped for not holding a valid 3D component.
    """

    received: int = 0
    lost: int = 0
    late: int = 0
    malformed: int = 0

    def summary(self) -> str:
        """One line: received, lost, late, malformed."""
        return f"received {self.received}, lost {self.lost}, late {self.late}, malformed {self.malformed}"


class _Malformed(ValueError):
    """A data packet without a valid 3D component (internal: counted and skipped)."""


@dataclass(frozen=True)
class _End:
    """The queue's last item: why the stream ended."""

    reason: str


_MALFORMED = object()


class QtmSource:
    """A `MarkerSource` streaming 3D frames from QTM (see the module doc).

    Iterating yields (time [s], markers (M, 3) [m]) per accepted frame, times non-decreasing; it ends
    when `stop` is set, `seconds` have passed since the source was opened, no usable frame came for
    `timeout` seconds, or QTM ends the stream (the measurement stops) or closes the connection.
    Opening connects, reads the parameters and starts the stream, or raises a one-line
    MarkerDataError (no QTM answering, no label in common with the model, qtm-rt missing).

    Args:
        url: 'qtm://HOST[:PORT]' of QTM (port 22223 by default).
        labels: The model's marker names, in model order.
        timeout: Time allowed to connect and for each command, and the idle time that ends the stream [s].
        seconds: End the stream this long after opening [s]; None = no limit.
        stop: Ends the stream when set (e.g. from a signal handler).
        unlabelled: Stream 3DNoLabels: yield (time [s], points (K, 3) [m]) in any order and number.

    Attributes:
        labels: The model's marker names.
        qtm_labels: The 3D labels QTM has, in its order (empty when unlabelled).
        rate: QTM's capture frequency [Hz] (General Frequency); 0 = unknown.
        url: 'qtm://HOST:PORT'.
        labelled: False when streaming 3DNoLabels.
        counts: QtmCounts, updated as frames are taken.
        last_receive_s: time.perf_counter() when the newest yielded frame arrived in the client [s].
        last_ids: QTM's ids of the newest yielded points (unlabelled), shape (K,).
        end_reason: Why the iteration ended (empty while it runs).
    """

    def __init__(
        self,
        url: str,
        labels: Sequence[str],
        timeout: float = 10.0,
        seconds: float | None = None,
        stop: threading.Event | None = None,
        unlabelled: bool = False,
    ) -> None:
        host, port = parse_qtm_url(url)
        self.url = f"qtm://[{host}]:{port}" if ":" in host else f"qtm://{host}:{port}"
        self._what = f"url {self.url}"
        check_idle_timeout(timeout)
        if not labels and not unlabelled:
            raise MarkerDataError(f"{self._what}: no model markers to match QTM's labels to; give the model's marker names")
        try:
            qtm_rt = importlib.import_module("qtm_rt")  # lazily: `import artic_est` stays fast
            qtm_packet = importlib.import_module("qtm_rt.packet")
        except ImportError:
            raise MarkerDataError(f"{self._what}: needs the qtm-rt package; pip install 'artic-est[live]'") from None
        self._qtm: ModuleType = qtm_rt
        self._component = qtm_packet.QRTComponentType.Component3dNoLabels if unlabelled else qtm_packet.QRTComponentType.Component3d
        self.labels: tuple[str, ...] = tuple(labels)
        self.qtm_labels: tuple[str, ...] = ()
        self.rate = 0.0
        self.labelled = not unlabelled
        self.timeout = float(timeout)
        self.seconds = seconds
        self.stop = stop if stop is not None else threading.Event()
        self.counts = QtmCounts()
        self.last_receive_s = math.nan
        self.last_ids: npt.NDArray[np.int64] = np.zeros(0, dtype=np.int64)
        self.end_reason = ""
        self._host, self._port = host, port
        self._take = self._put = np.zeros(0, dtype=np.intp)  # QTM's label index -> model marker index
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._ready = threading.Event()
        self._error: MarkerDataError | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing: asyncio.Event | None = None
        self._closed = False
        self._iterated = False
        self._opened = wallclock.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"qtm-rt {self.url}", daemon=True)
        self._thread.start()
        self._ready.wait(3 * self.timeout + 5)  # connect, GetParameters and StreamFrames: each bounded by timeout
        if self._error is not None or not self._ready.is_set():
            self.close()
            raise self._error or MarkerDataError(f"{self._what}: QTM did not start streaming within {3 * self.timeout:g} s")

    # the asyncio thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception as error:  # a bug, not QTM: raised by the constructor, or ends the iteration
            self._error = self._error or MarkerDataError(f"{self._what}: the qtm-rt thread failed ({type(error).__name__}: {error})")
        finally:
            self._ready.set()
            self._queue.put(_End("the connection to QTM closed"))

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._closing = asyncio.Event()
        qtm_rt, connection, step = self._qtm, None, f"RT protocol version {RT_VERSION}"
        try:
            connect = qtm_rt.connect(self._host, self._port, version=RT_VERSION, on_event=self._on_event,
                                     on_disconnect=self._on_disconnect, timeout=self.timeout)  # fmt: skip
            connection = await asyncio.wait_for(connect, self.timeout)  # qtm_rt.connect has no timeout of its own
            if connection is None:  # qtm_rt.connect returns None for any failure: find out which
                raise MarkerDataError(self._why_not_connected())
            step = "GetParameters"
            xml = await connection.get_parameters(["general"] if not self.labelled else ["general", "3d"])
            self._read_parameters(xml)
            step = "StreamFrames"
            if not self._closing.is_set():
                component = "3dnolabels" if not self.labelled else "3d"
                await connection.stream_frames(frames="allframes", components=[component], on_packet=self._on_packet)
                self._ready.set()
                await self._closing.wait()
        except MarkerDataError as error:
            self._error = error
        except TimeoutError:  # asyncio.TimeoutError is TimeoutError since Python 3.11
            self._error = MarkerDataError(
                f"{self._what}: QTM did not answer {step} within {self.timeout:g} s; check QTM is running with real-time output enabled"
            )
        except qtm_rt.QRTCommandException as error:
            self._error = MarkerDataError(f"{self._what}: QTM refused {step} ({error.value!r}); check QTM's real-time output settings")
        finally:
            if connection is not None and connection.has_transport():
                with contextlib.suppress(qtm_rt.QRTCommandException, OSError):
                    await connection.stream_frames_stop()
                if connection.has_transport():
                    connection.disconnect()
                await asyncio.sleep(0)  # let the transport close its socket

    def _why_not_connected(self) -> str:
        """The one-line reason qtm_rt.connect failed, from a plain TCP connect to the same address."""
        try:
            with socket.create_connection((self._host, self._port), timeout=min(self.timeout, 5.0)):
                pass
        except ConnectionRefusedError:
            reason = "connection refused"
        except socket.gaierror:
            reason = f"unknown host {self._host!r}"
        except TimeoutError:
            reason = "timed out"
        except OSError as error:
            reason = error.strerror or str(error)
        else:
            return (
                f"{self._what}: something answered but refused RT protocol version {RT_VERSION} (an older QTM, or not QTM); "
                "update QTM or check the port"
            )
        return f"{self._what}: no QTM answered ({reason}); check QTM is running with real-time output enabled"

    def _read_parameters(self, xml: bytes) -> None:
        """Frequency and labels from the GetParameters XML; the label -> model marker map."""
        try:
            root = ElementTree.fromstring(xml)
        except ElementTree.ParseError as error:
            raise MarkerDataError(f"{self._what}: QTM's parameters are not XML ({error})") from None
        frequency = root.findtext("General/Frequency")
        try:
            self.rate = float(frequency) if frequency is not None else 0.0
        except ValueError:
            self.rate = 0.0
        if not math.isfinite(self.rate) or self.rate < 0:
            self.rate = 0.0
        if not self.labelled:
            return
        self.qtm_labels = tuple((label.findtext("Name") or "").strip() for label in root.iterfind("The_3D/Label"))
        holder = "QTM" if self.qtm_labels else "QTM (no labelled markers: no AIM model applied?)"
        columns = label_columns(self.qtm_labels, self.labels, self._what, holder,
                                "rename the labels or the model's markers, or stream unlabelled points (`unlabelled`)")  # fmt: skip
        self._put = np.array([j for j, column in enumerate(columns) if column >= 0], dtype=np.intp)
        self._take = np.array([columns[j] for j in self._put], dtype=np.intp)

    def _on_packet(self, packet: object) -> None:
        """qtm-rt's callback, in the asyncio thread: decode a Data packet and queue it (never raises)."""
        received = wallclock.perf_counter()
        try:
            self._queue.put((*self._decode(packet), received))
        except (_Malformed, struct.error, ValueError, AttributeError, TypeError):
            self._queue.put(_MALFORMED)

    def _decode(self, packet) -> tuple[int, float, Array, npt.NDArray[np.int64]]:
        """(frame number, time [s], markers (M, 3) or points (K, 3) [m], ids (K,)) of a qtm_rt QRTPacket."""
        position = packet.components.get(self._component)
        if position is None:
            raise _Malformed("no 3D component")
        data: bytes = packet.data
        size, _ = COMPONENT_HEADER.unpack_from(data, position - COMPONENT_HEADER.size)
        count, _, _ = MARKER_COUNT.unpack_from(data, position)
        row = UNLABELLED_ROW if not self.labelled else LABELLED_ROW
        width = 1 if not self.labelled else 3
        expected = COMPONENT_HEADER.size + MARKER_COUNT.size + count * width * row.itemsize
        if size != expected or position - COMPONENT_HEADER.size + size > len(data):
            raise _Malformed("component size")
        values: Any = np.frombuffer(data, dtype=row, count=count * width, offset=position + MARKER_COUNT.size)
        ids = self.last_ids
        if self.labelled:
            if count != len(self.qtm_labels):
                raise _Malformed("marker count is not the label count")
            mm = values.reshape(count, 3)
            markers = np.full((len(self.labels), 3), np.nan)
            markers[self._put] = mm[self._take].astype(np.float64) * 1e-3
        else:
            markers = values["xyz"].astype(np.float64) * 1e-3
            ids = values["id"].astype(np.int64)
        if np.isinf(markers).any():
            raise _Malformed("infinite coordinate")
        return int(packet.framenumber), packet.timestamp * 1e-6, markers, ids

    def _on_event(self, event: object) -> None:
        if getattr(event, "name", "") in END_EVENTS:
            self._queue.put(_End(f"QTM ended the stream ({getattr(event, 'name', event)})"))
            if self._closing is not None:
                self._closing.set()

    def _on_disconnect(self, exc: object) -> None:
        self._queue.put(_End("QTM closed the connection"))
        if self._closing is not None:
            self._closing.set()

    # the consumer ---------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop streaming (StreamFrames Stop), disconnect and join the thread; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        loop, closing = self._loop, self._closing
        if loop is not None and closing is not None:
            try:
                loop.call_soon_threadsafe(closing.set)
            except RuntimeError:  # the loop has already finished
                pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=self.timeout + 5)

    def __enter__(self) -> QtmSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[tuple[float, Array]]:
        if self._iterated:
            return
        self._iterated = True
        counts, get, stop = self.counts, self._queue.get, self.stop
        deadline = math.inf if self.seconds is None else self._opened + self.seconds
        idle_since = wallclock.monotonic()
        newest, newest_t = -1, -math.inf
        reason = "stop"
        try:
            while not stop.is_set():
                now = wallclock.monotonic()
                wait = min(POLL_S, deadline - now, idle_since + self.timeout - now)
                if wait <= 0:
                    reason = f"{self.seconds:g} s passed" if now >= deadline else f"no frame for {self.timeout:g} s"
                    break
                try:
                    item = get(timeout=wait)
                except queue.Empty:
                    continue
                if type(item) is tuple:
                    number, t, markers, ids, received = item
                    if newest >= 0 and (number <= newest or t < newest_t):
                        counts.late += 1
                        continue
                    if newest >= 0:
                        counts.lost += number - newest - 1
                    newest, newest_t = number, t
                    counts.received += 1
                    self.last_receive_s, self.last_ids = received, ids
                    yield t, markers
                    idle_since = wallclock.monotonic()  # the consumer's time (a first step compiling kernels) is not idleness
                elif item is _MALFORMED:
                    counts.malformed += 1
                elif isinstance(item, _End):
                    reason = item.reason
                    break
        finally:
            self.end_reason = reason
            self.close()
