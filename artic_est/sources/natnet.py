"""Live marker frames from OptiTrack Motive over NatNet, in unicast, through the `natnet` package.

Address: ``natnet://HOST[:COMMAND_PORT][?data=DATA_PORT]``, IPv4 or a host name; the command port
is 1510 and the data port 1511 unless given (Motive's defaults). In Motive's streaming settings,
turn streaming on with Transmission Type "Unicast"; this source never joins a multicast group.

Unicast with `natnet` 0.3: the client binds its command socket to the local address that routes to
HOST (127.0.0.1 for a server on this machine) and its data socket to an ephemeral port on every
interface, sends NAT_CONNECT from the command socket and waits for NAT_SERVERINFO (2 s here);
Motive then sends every frame to that command socket, so the data port is what Motive announces
but nothing arrives on it. `natnet`'s command thread reads the frames and sends NAT_KEEPALIVE after
each packet (at least every 0.1 s), which keeps Motive streaming to it. Its callback hands each
parsed frame to this source through a queue (at most `QUEUE_FRAMES`: when the consumer falls that
far behind, the oldest frames are dropped and counted as lost); the command socket's receive
buffer is enlarged to `RECEIVE_BUFFER`. close() sends NAT_DISCONNECT.

Markers: how a model marker is found in a frame (by the model definitions, NAT_MODELDEF, asked for
on connecting), and which points `unlabelled=True` yields, is in `natnet_markers`.

Time: the frame's timestamp [s] (Motive's, from its camera frame counter; a simulated server sends
the recording's time). The frame's flags are not used (`natnet` 0.3 reads NatNet 4.x's from the
first bytes of the precision timestamp, which it does not know). Frame numbers count the frames: a
gap is lost frames; a frame whose number is not above the newest one's, or whose timestamp is below
it, is late and skipped, so the yielded times never decrease (Motive's looping playback restarts
its numbers: the frames are then skipped, with one warning, until they pass the newest one). A
frame that cannot be read (a non-finite timestamp, an infinite coordinate, a marker set whose size
differs from its description) is malformed and skipped.
"""

from __future__ import annotations

import math
import socket
import sys
import threading
import time as wallclock
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from queue import Empty, SimpleQueue
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import check_idle_timeout
from .natnet_markers import MalformedFrame, MarkerMap, frame_points
from .natnet_protocol import COMMAND_PORT, NAT_DISCONNECT, parse_natnet_url

Array = npt.NDArray[np.float64]

CONNECT_TIMEOUT_S = 2.0
"""How long to wait for NAT_SERVERINFO after NAT_CONNECT [s]."""
MODELDEF_TIMEOUT_S = 2.0
"""How long to wait for the model definitions after connecting [s] (asked again every 0.5 s)."""
QUEUE_FRAMES = 4096
"""Frames held for a consumer that falls behind (8.5 s at 480 Hz); older ones are dropped (lost)."""
RECEIVE_BUFFER = 1 << 22
"""Receive buffer asked for on natnet's command socket [bytes] (the OS may cap it)."""
SEEN_WINDOW = 4096
"""Frame numbers remembered to tell a late frame that fills a gap from a repeat."""
POLL_S = 0.05
"""How often a waiting iterator checks its stop event [s]."""


def _import_natnet(url: str) -> Any:
    try:
        import natnet
    except ImportError:
        raise MarkerDataError(f"url {url}: needs the natnet package; pip install 'artic-est[live]'") from None
    return natnet


def _resolve(host: str, url: str) -> str:
    try:
        return socket.gethostbyname(host)
    except (OSError, UnicodeError):
        raise MarkerDataError(f"url {url}: cannot resolve host {host!r}; give Motive's IPv4 address") from None


def _local_address(server_ip: str, url: str) -> str:
    """This machine's IPv4 address that routes to server_ip (a UDP connect: nothing is sent)."""
    if server_ip.startswith("127."):
        return "127.0.0.1"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((server_ip, COMMAND_PORT))
            return str(probe.getsockname()[0])
        except OSError as error:
            raise MarkerDataError(f"url {url}: no route to {server_ip} ({error.strerror or error}); check the network") from None


def _enlarge_receive_buffer(client: Any) -> None:
    """Ask for RECEIVE_BUFFER bytes on natnet's command socket (where unicast frames arrive).

    natnet 0.3 keeps the OS default (about 200 kB, 0.3 s of frames at 480 Hz), which a consumer
    holding the GIL for long could overflow. The socket is private to natnet: without it (another
    natnet version), nothing is changed.
    """
    sock = getattr(client, "_NatNetClient__command_socket", None)
    if isinstance(sock, socket.socket):
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        except OSError:
            pass


@dataclass
class NatNetCounts:
    """What a NatNetSource saw (mutable counters).

    Attributes:
        received: Frames accepted and yielded.
        lost: Frame numbers never seen between the first and the newest.
        late: Frames skipped for a frame number not above the newest accepted one's, or an earlier timestamp.
        malformed: Frames skipped for being unusable (see the module doc).
    """

    received: int = 0
    lost: int = 0
    late: int = 0
    malformed: int = 0

    def summary(self) -> str:
        """One line: received, lost, late, malformed."""
        return f"received {self.received}, lost {self.lost}, late {self.late}, malformed {self.malformed}"


_CLOSED = object()


class NatNetSource:
    """A `MarkerSource` of the frames a NatNet server (OptiTrack Motive) streams in unicast.

    Iterating yields (time [s], markers (M, 3) [m] in model order, NaN = missing), or with
    `unlabelled` (time [s], points (K, 3) [m]), for each accepted frame, with non-decreasing times;
    it ends when `stop` is set, `seconds` have passed since connecting, no frame came for `timeout`
    seconds (before the first one too), or close() was called. The rules are in the module doc and in
    `natnet_markers`'s.

    Args:
        url: 'natnet://HOST[:COMMAND_PORT][?data=DATA_PORT]'.
        labels: The model's marker names, in model order.
        timeout: Idle time that ends the stream [s].
        seconds: End the stream this long after connecting [s]; None = no limit.
        stop: Ends the stream when set (e.g. from a signal handler).
        unlabelled: Yield every point seen, labels ignored, instead of the model's markers.

    Attributes:
        labels: The model's marker names.
        labelled: False with `unlabelled`.
        rate: 0: NatNet's server info does not carry the frame rate.
        url: The server's address, normalised ('natnet://HOST:PORT?data=PORT').
        counts: NatNetCounts, updated as frames are taken.
        last_receive_s: time.perf_counter() when `natnet` handed over the newest frame taken [s].
        server_info: natnet.ServerInfo (application name, its version, the NatNet version).
        descriptions: The newest natnet.DataDescriptions received (None before any).
        marker_map: The MarkerMap from the model definitions (None with `unlabelled`).

    Raises:
        MarkerDataError: a bad URL, no natnet package, no server answering, no model definitions,
            or no model marker among them.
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
        check_idle_timeout(timeout)
        address = parse_natnet_url(url)
        if address.command_port == 0:
            raise MarkerDataError(f"url {url}: command port 0 is not a server's port; give Motive's (1510 by default)")
        self.url = address.url
        self.labels: tuple[str, ...] = tuple(labels)
        self.labelled = not unlabelled
        self.rate = 0.0
        self.timeout = float(timeout)
        self.seconds = seconds
        self.stop = stop if stop is not None else threading.Event()
        self.counts = NatNetCounts()
        self.last_receive_s = math.nan
        self.server_info: Any = None
        self.descriptions: Any = None
        self.marker_map: MarkerMap | None = None
        self._queue: SimpleQueue[Any] = SimpleQueue()
        self._described = threading.Event()
        self._closed = False
        self._client: Any = None
        natnet = _import_natnet(url)
        server_ip = _resolve(address.host, url)
        client = natnet.NatNetClient(
            server_ip_address=server_ip,
            local_ip_address=_local_address(server_ip, url),
            command_port=address.command_port,
            data_port=address.data_port,
            use_multicast=False,
        )
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        client.on_data_description_received_event.handlers.append(self._on_descriptions)
        self._client = client
        try:
            try:
                client.connect(timeout=CONNECT_TIMEOUT_S)
            except TimeoutError:
                raise MarkerDataError(
                    f"url {url}: no NatNet server answered in {CONNECT_TIMEOUT_S:g} s; check Motive's streaming is on, in unicast"
                ) from None
            except Exception as error:  # natnet's socket errors, or a first packet it cannot parse
                raise MarkerDataError(
                    f"url {url}: cannot connect ({type(error).__name__}: {error}); check the address and Motive's streaming settings"
                ) from None
            self.server_info = client.server_info
            _enlarge_receive_buffer(client)
            client.run_async()
            client.request_modeldef()
            self._opened = wallclock.monotonic()
            if self.labelled:
                self._wait_for_descriptions(client, url)
        except BaseException:
            self.close()
            raise

    def _wait_for_descriptions(self, client: Any, url: str) -> None:
        deadline = wallclock.monotonic() + MODELDEF_TIMEOUT_S
        while not self._described.wait(0.5):
            if wallclock.monotonic() >= deadline:
                raise MarkerDataError(f"url {url}: the server sent no model definitions in {MODELDEF_TIMEOUT_S:g} s; is it Motive?")
            client.request_modeldef()
        self.marker_map = marker_map = MarkerMap.build(self.descriptions, self.labels, f"url {url}")
        if marker_map.missing:
            print(f"warning: {url}: model markers absent from the data, treated as missing: {list(marker_map.missing)}", file=sys.stderr)
        if marker_map.extra:
            print(f"notice: {url}: ignoring labels the model does not use: {list(marker_map.extra)}", file=sys.stderr)

    # natnet's thread ----------------------------------------------------------------------------

    def _on_frame(self, frame: Any) -> None:
        queue = self._queue
        queue.put((wallclock.perf_counter(), frame))
        if queue.qsize() > QUEUE_FRAMES:
            try:
                queue.get_nowait()  # the oldest: the consumer sees a gap, counted as lost
            except Empty:
                pass

    def _on_descriptions(self, descriptions: Any) -> None:
        self.descriptions = descriptions
        if self.marker_map is not None:  # a later update: follow it if it still names the model's markers
            try:
                self.marker_map = MarkerMap.build(descriptions, self.labels, self.url)
            except MarkerDataError:
                pass
        self._described.set()

    # the consumer -------------------------------------------------------------------------------

    def close(self) -> None:
        """Send NAT_DISCONNECT, stop natnet's threads and close its sockets (idempotent)."""
        if self._closed:
            return
        self._closed = True
        client, self._client = self._client, None
        if client is not None:
            if client.connected:
                try:
                    client.send_request(NAT_DISCONNECT)
                except OSError:
                    pass
            client.shutdown()
        self._queue.put(_CLOSED)

    def __enter__(self) -> NatNetSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[tuple[float, Array]]:
        queue, counts = self._queue, self.counts
        seen: set[int] = set()
        order: deque[int] = deque()
        first = newest = -1
        newest_t = -math.inf
        unique = 0
        warned_restart = False
        deadline = math.inf if self.seconds is None else self._opened + self.seconds
        idle_since = wallclock.monotonic()
        while not (self.stop.is_set() or self._closed):
            try:
                item = queue.get(timeout=POLL_S)
            except Empty:
                now = wallclock.monotonic()
                if self._closed or now >= deadline or now - idle_since >= self.timeout:
                    return
                continue
            if item is _CLOSED:
                return
            received_s, frame = item
            idle_since = wallclock.monotonic()
            if idle_since >= deadline:
                return
            number, t = int(frame.prefix.frame_number), float(frame.suffix.timestamp)
            if first >= 0 and (number <= newest or t < newest_t):
                counts.late += 1
                if number > first and number not in seen:  # it arrived, too late to use: not lost
                    unique += 1
                    self._remember(number, seen, order)
                    newest = max(newest, number)
                    counts.lost = newest - first + 1 - unique
                if not warned_restart and (number < newest - SEEN_WINDOW or t < newest_t - 1.0):
                    warned_restart = True
                    print(f"warning: {self.url}: frame numbers went back ({newest} -> {number}); skipping until they pass", file=sys.stderr)
                continue
            try:
                if not math.isfinite(t):
                    raise MalformedFrame("non-finite timestamp")
                if self.marker_map is not None:
                    markers = self.marker_map.markers(frame)
                else:
                    markers = frame_points(frame)
            except MalformedFrame:
                counts.malformed += 1
                continue
            if first < 0:
                first = number
            newest, newest_t = number, t
            unique += 1
            self._remember(number, seen, order)
            counts.lost = newest - first + 1 - unique
            counts.received += 1
            self.last_receive_s = received_s
            yield t, markers

    @staticmethod
    def _remember(number: int, seen: set[int], order: deque[int]) -> None:
        seen.add(number)
        order.append(number)
        if len(order) > SEEN_WINDOW:
            seen.discard(order.popleft())
