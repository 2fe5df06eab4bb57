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

Markers. The model definitions (NAT_MODELDEF, asked for on connecting) name the markers of each
marker set (Motive asset) in order. A model marker matches a described marker by its full name, or
by the name without its set's prefix ("Hand:m1" or "Hand_m1" is "m1" in set "Hand"); the legacy
set "all" is used only when it is the only one. Model markers no set describes are NaN (one
warning line on stderr), described markers the model does not use are ignored (one notice line).
In each frame a marker's position comes from its set's marker-set data, or, when the frame has
none for that set (Motive's "Asset Markers" streaming off), from the labelled marker whose id is
asset id << 16 | member (asset id: the rigid body, skeleton or asset description of the same
name, else the set's 1-based order; member: the marker's 1-based place in the set). A marker is
NaN when that labelled marker is flagged occluded (Motive's model-filled positions included: the
filter has its own model), or when its position is 0, 0, 0 (how Motive streams an untracked
member) or not finite. NatNet carries no unit: positions are taken in metres, Motive's default
(leave its streaming "Scale" at 1).

Unlabelled (`unlabelled=True`): each frame yields the points the cameras saw, in no particular
order: every labelled-marker entry not flagged occluded (labelled by an asset or not: its label is
ignored) and the legacy unlabelled ("other") markers not already among them; when a frame has no
labelled-marker list, the marker-set positions instead. Points at 0, 0, 0 or not finite are left out.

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
import re
import socket
import sys
import threading
import time as wallclock
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from queue import Empty, SimpleQueue
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import check_idle_timeout

Array = npt.NDArray[np.float64]

COMMAND_PORT = 1510
"""Motive's default command port."""
DATA_PORT = 1511
"""Motive's default data port."""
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
NAT_DISCONNECT = 9
OCCLUDED_FLAG = 0x01
PREFIX_SEPARATORS = (":", "_")
"""What may join a marker set's name and a marker's name in Motive's marker names."""
URL_FORM = "natnet://HOST[:COMMAND_PORT][?data=DATA_PORT], e.g. natnet://127.0.0.1 (ports 1510 and 1511 by default)"
_URL = re.compile(r"natnet://(?P<host>[^:/?#\[\]@\s]+)(?::(?P<port>[0-9]{1,5}))?/?(?:\?(?P<query>[^#]*))?")


class NatNetAddress(NamedTuple):
    """A NatNet server's address.

    Attributes:
        host: Host name or IPv4 address.
        command_port: UDP port of the commands (0 = any free port, for a server).
        data_port: UDP port the server streams from (0 = any free port, for a server).
    """

    host: str
    command_port: int
    data_port: int

    @property
    def url(self) -> str:
        """The address as 'natnet://HOST:COMMAND_PORT?data=DATA_PORT'."""
        return f"natnet://{self.host}:{self.command_port}?data={self.data_port}"


def parse_natnet_url(url: str, what: str = "--source") -> NatNetAddress:
    """The address of 'natnet://HOST[:COMMAND_PORT][?data=DATA_PORT]', or a one-line MarkerDataError naming `what`."""

    def bad(reason: str = "") -> MarkerDataError:
        return MarkerDataError(f"{what}: {url!r} is not a NatNet address{reason}; write {URL_FORM}")

    match = _URL.fullmatch(url.strip())
    if match is None:
        raise bad(" (IPv4 or a host name, no IPv6)" if url.startswith("natnet://[") else "")
    command_port, data_port = int(match["port"] or COMMAND_PORT), DATA_PORT
    for item in filter(None, (match["query"] or "").split("&")):
        key, _, value = item.partition("=")
        if key != "data" or not re.fullmatch("[0-9]{1,5}", value):
            raise bad(f" (option {item!r}: the only one is data=PORT)")
        data_port = int(value)
    if command_port > 65535 or data_port > 65535:
        raise bad(" (a port is above 65535)")
    return NatNetAddress(match["host"], command_port, data_port)


def _import_natnet(url: str) -> Any:
    try:
        import natnet
    except ImportError:
        raise MarkerDataError(f"--source {url}: needs the natnet package; pip install 'artic-est[live]'") from None
    return natnet


def _strip_prefix(name: str, set_name: str) -> str:
    for separator in PREFIX_SEPARATORS:
        if name.startswith(set_name + separator) and len(name) > len(set_name) + 1:
            return name[len(set_name) + 1 :]
    return name


class MalformedFrame(ValueError):
    """A NatNet frame this source cannot use (internal: NatNetSource counts and skips it)."""


@dataclass(frozen=True)
class MarkerMap:
    """Where each model marker is in a NatNet frame (the rules are in the module doc).

    Attributes:
        labels: The M model marker names, in model order.
        sets: {marker set name: (its size in the description, member indices (k,), model columns (k,))}.
        ids: {labelled-marker id (asset id << 16 | 1-based member): model column}.
        missing: Model markers no marker set describes.
        extra: Described marker names (full) that the model does not use.
    """

    labels: tuple[str, ...]
    sets: dict[str, tuple[int, npt.NDArray[np.intp], npt.NDArray[np.intp]]]
    ids: dict[int, int]
    missing: tuple[str, ...]
    extra: tuple[str, ...]

    @classmethod
    def build(cls, descriptions: Any, labels: Sequence[str], source: str = "natnet") -> MarkerMap:
        """Match `labels` to the marker sets of `descriptions` (a natnet.DataDescriptions).

        Raises:
            MarkerDataError: no marker set is described, or none of its markers is a model marker.
        """
        described = [s for s in descriptions.marker_sets if s.name != "all"] or list(descriptions.marker_sets)
        if not described:
            raise MarkerDataError(
                f"{source}: the server describes no marker set; in Motive, create an asset whose markers are named as the model's "
                f"({list(labels)[:12]}), or use --unlabelled"
            )
        asset_ids: dict[str, int] = {}
        for group in (descriptions.rigid_bodies, descriptions.skeletons):
            asset_ids.update((d.name, int(d.id_num)) for d in group if d.name is not None)
        asset_ids.update((a.name, int(a.asset_id)) for a in descriptions.assets)
        full: dict[str, tuple[str, int, int]] = {}
        short: dict[str, tuple[str, int, int]] = {}
        for order, marker_set in enumerate(described, start=1):
            asset = asset_ids.get(marker_set.name, order)
            for member, name in enumerate(marker_set.marker_names):
                slot = (marker_set.name, member, (asset << 16) | (member + 1))
                full.setdefault(name, slot)
                short.setdefault(_strip_prefix(name, marker_set.name), slot)
        columns: dict[str, list[tuple[int, int]]] = {}
        ids: dict[int, int] = {}
        used: set[tuple[str, int]] = set()
        missing = []
        for column, label in enumerate(labels):
            found = full[label] if label in full else short.get(label)
            if found is None or found[:2] in used:
                missing.append(label)
                continue
            used.add(found[:2])
            columns.setdefault(found[0], []).append((found[1], column))
            ids[found[2]] = column
        if not used:
            names = [n for s in described for n in s.marker_names]
            raise MarkerDataError(
                f"{source}: no marker label in common with the model; the server has {names[:12]}, "
                f"model expects {list(labels)}; rename the markers in Motive or the model's markers"
            )
        extra = tuple(n for s in described for i, n in enumerate(s.marker_names) if (s.name, i) not in used)
        sets = {}
        for marker_set in described:
            if marker_set.name in columns:
                members, model_columns = zip(*columns[marker_set.name])
                sets[marker_set.name] = (len(marker_set.marker_names), np.array(members, np.intp), np.array(model_columns, np.intp))
        return cls(tuple(labels), sets, ids, tuple(missing), extra)

    def markers(self, frame: Any) -> Array:
        """Positions (M, 3) [m] of the model's markers in a natnet.DataFrame, NaN = missing; MalformedFrame if unusable."""
        out = np.full((len(self.labels), 3), np.nan)
        filled = np.zeros(len(self.labels), dtype=bool)
        for marker_set in frame.marker_sets or ():
            entry = self.sets.get(marker_set.model_name)
            if entry is None:
                continue
            size, members, columns = entry
            if len(marker_set.marker_pos_list) != size:
                n = len(marker_set.marker_pos_list)
                raise MalformedFrame(f"marker set {marker_set.model_name!r} has {n} markers, described {size}")
            if size:
                out[columns] = np.asarray(marker_set.marker_pos_list, dtype=float)[members]
                filled[columns] = True
        for marker in frame.labeled_markers or ():
            column = self.ids.get(marker.id_num)
            if column is None:
                continue
            if marker.param is not None and marker.param & OCCLUDED_FLAG:
                out[column] = np.nan
            elif not filled[column]:
                out[column] = marker.pos
        return _checked(out, keep_rows=True)


def _checked(points: Array, keep_rows: bool) -> Array:
    """NaN (or, without keep_rows, drop) rows at 0, 0, 0 or with a NaN; MalformedFrame on an infinite coordinate."""
    if np.isinf(points).any():
        raise MalformedFrame("infinite coordinate")
    unusable = (points == 0).all(axis=1) | np.isnan(points).any(axis=1)
    if keep_rows:
        points[unusable] = np.nan
        return points
    return points[~unusable]


def frame_points(frame: Any) -> Array:
    """The points (K, 3) [m] seen in a natnet.DataFrame, labels ignored (the rules are in the module doc)."""
    points = [m.pos for m in frame.labeled_markers or () if m.param is None or not m.param & OCCLUDED_FLAG]
    if not frame.labeled_markers:
        points = [p for s in frame.marker_sets or () for p in s.marker_pos_list]
    seen = set(points)
    points += [p for p in frame.unlabeled_marker_pos or () if p not in seen]
    return _checked(np.array(points, dtype=float).reshape(-1, 3), keep_rows=False)


def _resolve(host: str, url: str) -> str:
    try:
        return socket.gethostbyname(host)
    except (OSError, UnicodeError):
        raise MarkerDataError(f"--source {url}: cannot resolve host {host!r}; give Motive's IPv4 address") from None


def _local_address(server_ip: str, url: str) -> str:
    """This machine's IPv4 address that routes to server_ip (a UDP connect: nothing is sent)."""
    if server_ip.startswith("127."):
        return "127.0.0.1"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((server_ip, COMMAND_PORT))
            return str(probe.getsockname()[0])
        except OSError as error:
            raise MarkerDataError(f"--source {url}: no route to {server_ip} ({error.strerror or error}); check the network") from None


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
    seconds (before the first one too), or close() was called. The rules are in the module doc.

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
            raise MarkerDataError(f"--source {url}: command port 0 is not a server's port; give Motive's (1510 by default)")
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
                    f"--source {url}: no NatNet server answered in {CONNECT_TIMEOUT_S:g} s; check Motive's streaming is on, in unicast"
                ) from None
            except Exception as error:  # natnet's socket errors, or a first packet it cannot parse
                raise MarkerDataError(
                    f"--source {url}: cannot connect ({type(error).__name__}: {error}); check the address and Motive's streaming settings"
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
                raise MarkerDataError(f"--source {url}: the server sent no model definitions in {MODELDEF_TIMEOUT_S:g} s; is it Motive?")
            client.request_modeldef()
        self.marker_map = marker_map = MarkerMap.build(self.descriptions, self.labels, f"--source {url}")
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
