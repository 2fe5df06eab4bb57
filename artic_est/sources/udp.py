"""Live marker frames over UDP, one datagram per frame: the datagram protocol and the receiving source.

Marker datagram, binary (little-endian)::

    offset  type            field
    0       4 bytes         magic b"AEM1"
    4       uint32          sequence number (+1 per frame; gaps are lost frames)
    8       float64         timestamp [s]
    16      uint32          n_markers
    20      n × 3 float64   x, y, z per marker [m] in the model's marker order; NaN = missing

Marker datagram, JSON (UTF-8): ``{"seq": 12, "t": 0.025, "markers": [[x, y, z], null, ...]}``
(in the model's order, ``null`` = missing) or by name ``{"seq": 12, "t": 0.025, "markers":
{"m1": [x, y, z], ...}}`` (absent or ``null`` = missing; unknown names are ignored).

`UdpSource` counts and skips, never raising: malformed datagrams (bad magic, size, JSON, marker
count, a non-finite time or an infinite coordinate), duplicates (a sequence number already seen),
late ones (a sequence number below the newest, or a timestamp before the newest accepted frame);
lost frames are the sequence numbers never seen between the first and the newest. A sender that
restarts (its numbering or clock jumps back) starts a new segment, said on stderr and counted
(`sequence.FrameOrder`: wrap-around, absurd gaps and time shifts).
"""

from __future__ import annotations

import json
import math
import socket
import struct
import sys
import threading
import time as wallclock
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import check_idle_timeout
from .sequence import FrameOrder

Array = npt.NDArray[np.float64]

FRAME_MAGIC = b"AEM1"
FRAME_HEADER = struct.Struct("<4sIdI")  # magic, seq, t [s], n_markers: 20 bytes
MAX_DATAGRAM = 65507
"""Largest UDP payload over IPv4 [bytes]."""
POLL_S = 0.05
"""How often a waiting receiver checks its stop event [s]."""


class MalformedDatagram(ValueError):
    """A datagram that is not a marker frame (internal: UdpSource counts and skips it)."""


def parse_udp_url(url: str) -> tuple[str, int]:
    """(host, port) of 'udp://HOST:PORT' (port 0 = any free port), or a one-line MarkerDataError."""
    prefix = "udp://"
    rest = url[len(prefix):] if url.startswith(prefix) else None
    host, sep, port_text = (rest or "").rpartition(":")
    if rest is None or not sep or not host or not port_text.isdigit() or int(port_text) > 65535:
        raise MarkerDataError(f"url: {url!r} is not a UDP address; write udp://HOST:PORT, e.g. udp://127.0.0.1:9870")
    return host.strip("[]"), int(port_text)


# marker datagrams -----------------------------------------------------------------------------


def encode_frame(seq: int, t: float, markers: npt.ArrayLike, fmt: str = "binary", labels: Sequence[str] | None = None) -> bytes:
    """One marker datagram.

    Args:
        seq: Sequence number (uint32).
        t: Timestamp [s].
        markers: Positions (M, 3) [m], NaN = missing.
        fmt: "binary", "json" (a list in marker order) or "json-names" (an object by label).
        labels: The M marker names, for "json-names".
    """
    markers = np.asarray(markers, dtype=float).reshape(-1, 3)
    if fmt == "binary":
        return FRAME_HEADER.pack(FRAME_MAGIC, seq & 0xFFFFFFFF, float(t), len(markers)) + markers.astype("<f8").tobytes()
    rows = [None if np.isnan(p).any() else [float(v) for v in p] for p in markers]
    if fmt == "json":
        body: object = rows
    elif fmt == "json-names":
        if labels is None or len(labels) != len(rows):
            raise MarkerDataError(f"json-names needs one label per marker ({len(rows)}), got {labels!r}")
        body = {name: row for name, row in zip(labels, rows)}
    else:
        raise MarkerDataError(f"format {fmt!r} is not a marker datagram format; write binary, json or json-names")
    return json.dumps({"seq": int(seq), "t": float(t), "markers": body}).encode("utf-8")


def _json_point(value: object) -> list[float]:
    if value is None:
        return [math.nan] * 3
    if not isinstance(value, list) or len(value) != 3:
        raise MalformedDatagram("a marker is not [x, y, z] or null")
    point = [math.nan if v is None else v for v in value]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in point):
        raise MalformedDatagram("a coordinate is not a number")
    return [float(v) for v in point]


def decode_frame(
    datagram: bytes, labels: Sequence[str], index: dict[str, int] | None = None, any_count: bool = False
) -> tuple[int, float, Array]:
    """(seq, t [s], markers (M, 3) [m]) of a marker datagram (binary or JSON), or MalformedDatagram.

    With any_count (unlabelled points): any number of points, the labels and names ignored.
    """
    m = len(labels)
    if datagram[:4] == FRAME_MAGIC:
        if len(datagram) < FRAME_HEADER.size:
            raise MalformedDatagram("truncated header")
        _, seq, t, n = FRAME_HEADER.unpack_from(datagram)
        if (n != m and not any_count) or len(datagram) != FRAME_HEADER.size + 24 * n:
            raise MalformedDatagram(f"{n} markers in {len(datagram)} bytes, expected {m}")
        markers = np.frombuffer(datagram, dtype="<f8", count=3 * n, offset=FRAME_HEADER.size).reshape(n, 3)
    elif datagram[:1] in (b"{", b" ", b"\n", b"\t", b"\r"):
        try:
            message = json.loads(datagram.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise MalformedDatagram("not JSON") from None
        if not isinstance(message, dict) or not {"seq", "t", "markers"} <= message.keys():
            raise MalformedDatagram("JSON without seq, t and markers")
        seq, t, body = message["seq"], message["t"], message["markers"]
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 0xFFFFFFFF:
            raise MalformedDatagram("seq is not a uint32")
        if isinstance(t, bool) or not isinstance(t, (int, float)):
            raise MalformedDatagram("t is not a number")
        if isinstance(body, dict) and any_count:
            body = list(body.values())
        if isinstance(body, list):
            if len(body) != m and not any_count:
                raise MalformedDatagram(f"{len(body)} markers, expected {m}")
            markers = np.array([_json_point(p) for p in body], dtype=float).reshape(len(body), 3)
        elif isinstance(body, dict):
            index = index if index is not None else {name: i for i, name in enumerate(labels)}
            markers = np.full((m, 3), np.nan)
            for name, p in body.items():
                if name in index:
                    markers[index[name]] = _json_point(p)
        else:
            raise MalformedDatagram("markers is neither a list nor an object")
        t = float(t)
    else:
        raise MalformedDatagram("unknown magic")
    if not math.isfinite(t):
        raise MalformedDatagram("non-finite timestamp")
    if np.isinf(markers).any():
        raise MalformedDatagram("infinite coordinate")
    return int(seq), float(t), markers


@dataclass
class UdpCounts:
    """What a UdpSource saw (mutable counters).

    Attributes:
        received: Frames accepted and yielded.
        lost: Sequence numbers never seen between the first and the newest.
        late: Datagrams skipped for arriving after a newer frame (seq or timestamp backwards).
        duplicate: Datagrams skipped for repeating a sequence number already seen.
        malformed: Datagrams skipped for not being a valid marker frame.
        restarts: Times the sender restarted (its numbering or clock jumped: `sequence.FrameOrder`).
    """

    received: int = 0
    lost: int = 0
    late: int = 0
    duplicate: int = 0
    malformed: int = 0
    restarts: int = 0

    @property
    def skipped(self) -> int:
        """Datagrams that arrived but were not used: late + duplicate + malformed."""
        return self.late + self.duplicate + self.malformed

    @property
    def datagrams(self) -> int:
        """Datagrams that arrived: received + skipped."""
        return self.received + self.skipped

    def summary(self) -> str:
        """One line: received, lost, late, duplicate, malformed, sender restarts."""
        return (
            f"received {self.received}, lost {self.lost}, late {self.late}, "
            f"duplicate {self.duplicate}, malformed {self.malformed}, restarts {self.restarts}"
        )


class UdpSource:
    """A `MarkerSource` receiving one marker frame per datagram (binary or JSON, see the module doc).

    Iterating yields (time [s], markers (M, 3) [m]) for each accepted frame, in arrival order with
    non-decreasing times; it ends when `stop` is set, `seconds` have passed since the socket was
    opened, or no datagram arrives for `timeout` seconds (before the first one too).

    Args:
        url: 'udp://HOST:PORT' to bind; port 0 picks a free port (see `url` afterwards).
        labels: Marker names in model order (JSON frames by name are matched to them).
        n_markers: Instead of labels: the marker count (labels become m0, m1, ...).
        timeout: Idle time that ends the stream [s].
        rate: Nominal frame rate [Hz], for MarkerSource users; 0 = unknown.
        seconds: End the stream this long after opening [s]; None = no limit.
        stop: Ends the stream when set (e.g. from a signal handler).
        unlabelled: Points without labels (`--unlabelled`): a datagram may hold any number of
            points, names are ignored, and each frame yields its visible points (K, 3) only.

    Attributes:
        counts: UdpCounts, updated as datagrams arrive.
        last_receive_s: time.perf_counter() when the newest datagram's recvfrom returned [s].
    """

    def __init__(
        self,
        url: str,
        labels: Sequence[str] | None = None,
        n_markers: int | None = None,
        timeout: float = 10.0,
        rate: float = 0.0,
        seconds: float | None = None,
        stop: threading.Event | None = None,
        unlabelled: bool = False,
    ) -> None:
        if labels is None:
            if n_markers is None or n_markers < 1:
                raise MarkerDataError("UdpSource: give the marker labels or n_markers >= 1")
            labels = [f"m{i}" for i in range(n_markers)]
        check_idle_timeout(timeout)
        self.labels: tuple[str, ...] = tuple(labels)
        self.labelled = not unlabelled
        self.rate: float = float(rate)
        self.timeout = float(timeout)
        self.seconds = seconds
        self.stop = stop if stop is not None else threading.Event()
        self.counts = UdpCounts()
        self.last_receive_s = math.nan
        self._index = {name: i for i, name in enumerate(self.labels)}
        host, port = parse_udp_url(url)
        self._socket = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
            self._socket.bind((host, port))
        except OSError as error:
            self._socket.close()
            raise MarkerDataError(f"url {url}: cannot listen ({error.strerror or error}); pick another port") from None
        bound_host, bound_port = self._socket.getsockname()[:2]
        self.url = f"udp://{bound_host}:{bound_port}"
        self._opened = wallclock.monotonic()

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the socket is bound to."""
        return self._socket.getsockname()[:2]

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()

    def __enter__(self) -> UdpSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[tuple[float, Array]]:
        sock, counts, labels, index = self._socket, self.counts, self.labels, self._index
        order = FrameOrder(counts)
        deadline = math.inf if self.seconds is None else self._opened + self.seconds
        idle_since = wallclock.monotonic()  # since the last frame used was handed over: junk or late datagrams do not keep the stream up
        buffer = bytearray(MAX_DATAGRAM)
        view = memoryview(buffer)
        sock.settimeout(POLL_S)
        while not self.stop.is_set():
            try:
                size = sock.recv_into(buffer)
            except (TimeoutError, InterruptedError):
                now = wallclock.monotonic()
                if now >= deadline or now - idle_since >= self.timeout:
                    return
                continue
            except OSError:
                if self.stop.is_set():
                    return
                raise
            self.last_receive_s = wallclock.perf_counter()
            now = wallclock.monotonic()
            if now >= deadline or now - idle_since >= self.timeout:
                return
            try:
                seq, t, markers = decode_frame(bytes(view[:size]), labels, index, any_count=not self.labelled)
            except MalformedDatagram:
                counts.malformed += 1
                continue
            used_t = order.accept(seq, t)
            if order.event is not None:
                print(f"udp: {order.event}", file=sys.stderr, flush=True)
                order.event = None
            if used_t is None:
                continue
            yield used_t, (markers[~np.isnan(markers[:, 0])] if not self.labelled else markers)
            idle_since = wallclock.monotonic()  # the consumer's time (a first step compiling kernels) is not idleness
