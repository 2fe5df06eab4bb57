"""A simulated OptiTrack Motive: a NatNet server that streams a recording to unicast clients.

`NatNetServer` answers what a NatNet client asks on the command port and streams the frames of a
`MarkerData` to every connected client, so `track --source natnet://127.0.0.1` can be tried (and
tested) without a camera system: ``artic-est simulate --stream natnet://127.0.0.1`` serves a
simulated recording through `serve_natnet`. It speaks the NatNet wire protocol Motive speaks
(`natnet_protocol` gives the packets), version 4.1 (as Motive 3.1 streams) by default or 3.1 (as
Motive 2.x), in unicast only: it never sends to a multicast group. It describes one marker set,
`set_name`, whose markers are named ``"<set_name>:<label>"`` (`prefixed`) or ``"<label>"``.

Unicast, as Motive does it: a client sends NAT_CONNECT to the command port (default 1510) from
its command socket; the server answers NAT_SERVERINFO to that address and from then on sends
every NAT_FRAMEOFDATA to that same address (the client's command socket: in unicast the client's
data socket is bound to an ephemeral port it never announces). The frames leave from the data
port (default 1511). A client stays connected while it sends anything (NAT_KEEPALIVE, which the
`natnet` client sends after each packet it reads and at least every 0.1 s) within
`client_timeout`; NAT_DISCONNECT removes it at once.

Streaming starts when the first client is ready and runs through the recording once, paced at its
timestamps (`realtime`) or as fast as the server can pack (a client may then lose frames from a
full socket buffer), to every client ready at the time. A client is ready from its first
NAT_REQUEST_MODELDEF (its receiving threads run by then), or `READY_S` after its NAT_CONNECT if it
never asks: unlike Motive, which streams from the moment a client connects, so that the frames
do not pile up while the client is still connecting. If every client leaves before the end, the
server waits for the next one and starts again from the first frame. Frame numbers are the
frame indices 0, 1, ...; a marker missing (NaN) in the recording is streamed as occluded.
"""

from __future__ import annotations

import socket
import struct
import threading
import time as wallclock
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import MarkerData
from .natnet_frames import check_fits, checked_unlabelled, frame_entries
from .natnet_protocol import (
    HEADER,
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_KEEPALIVE,
    NAT_REQUEST,
    NAT_REQUEST_FRAMEOFDATA,
    NAT_REQUEST_MODELDEF,
    NAT_RESPONSE,
    NAT_UNRECOGNIZED_REQUEST,
    check_version,
    encode_frame,
    encode_model_definitions,
    encode_packet,
    encode_server_info,
    parse_natnet_url,
)

READY_S = 1.0
"""A client gets frames from its first NAT_REQUEST_MODELDEF on, or this long after its NAT_CONNECT [s]."""
POLL_S = 0.05
"""How often the server's threads check for close() [s]."""


@dataclass(frozen=True)
class NatNetServeCounts:
    """What a NatNetServer sent in its latest pass through the recording.

    Attributes:
        frames: Frames of the recording.
        sent: Frames sent (to every client connected at the time).
        dropped: Frames deliberately not sent (`loss`).
        clients: Clients that connected since the server started.
        passes: Complete passes through the recording.
        dropped_frames: The frame numbers dropped.
    """

    frames: int
    sent: int
    dropped: int
    clients: int
    passes: int
    dropped_frames: tuple[int, ...] = ()


class NatNetServer:
    """A simulated Motive streaming `data` over NatNet in unicast (protocol in `natnet_protocol`).

    Use as a context manager, or start() and close(). Threads: one answers the command port, one
    streams the frames.

    Args:
        data: The recording (labels = the model's marker names, positions [m], NaN = occluded).
        host: IPv4 address to listen on (127.0.0.1 keeps every packet on this machine).
        command_port: UDP port of the commands (Motive: 1510); 0 picks a free one.
        data_port: UDP port the frames leave from (Motive: 1511); 0 picks a free one.
        realtime: Pace the frames at their timestamps; False sends them as fast as possible.
        set_name: Name of the marker set (the Motive asset) the markers belong to.
        natnet_version: (4, 1) or (3, 1).
        prefixed: Name the markers "<set_name>:<label>" (as Motive's exports do); False: "<label>".
        labelled: Stream the markers as the labelled marker set; False: as unlabelled markers in a
            random order, with no marker set described (Motive without an asset).
        marker_sets: Stream the marker set's positions (Motive's "Asset Markers"); False: the
            named markers come only in the labelled-marker list.
        unlabelled: Extra unlabelled markers (T, K, 3) [m] per frame (NaN = not seen), e.g. stray
            reflections; streamed in the labelled-marker list (asset 0) and the legacy list.
        loss: Probability that a frame is not sent (for tests); its frame number is skipped.
        seed: Seed of `loss` and of the unlabelled order.
        client_timeout: A client that sent nothing for this long is dropped [s].
        log_sends: Keep (frame number, time.monotonic() just before sending it) in `send_log`.
    """

    def __init__(
        self,
        data: MarkerData,
        host: str = "127.0.0.1",
        command_port: int = 0,
        data_port: int = 0,
        realtime: bool = True,
        set_name: str = "MarkerSet",
        natnet_version: tuple[int, int] = (4, 1),
        prefixed: bool = True,
        labelled: bool = True,
        marker_sets: bool = True,
        unlabelled: npt.ArrayLike | None = None,
        loss: float = 0.0,
        seed: int = 0,
        client_timeout: float = 5.0,
        log_sends: bool = False,
    ) -> None:
        if not 0 <= loss <= 1:
            raise MarkerDataError(f"loss: {loss} is not a probability in [0, 1]")
        if not client_timeout > 0:
            raise MarkerDataError(f"client_timeout: {client_timeout} s is not > 0")
        if len(data) == 0:
            raise MarkerDataError("NatNetServer: the recording has no frames")
        self.data = data
        self.host = host
        self.realtime = realtime
        self.set_name = set_name
        self.version = check_version(natnet_version)
        self.labelled = labelled
        self.stream_marker_sets = marker_sets
        self.loss = float(loss)
        self.client_timeout = float(client_timeout)
        self.names = [f"{set_name}:{label}" if prefixed else label for label in data.labels]
        self.unlabelled = None if unlabelled is None else checked_unlabelled(unlabelled, len(data))
        check_fits(set_name, self.names, self.data.markers.shape[1] + (0 if self.unlabelled is None else self.unlabelled.shape[1]))
        self._loss_rng, self._order_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self._requested_ports = (command_port, data_port)
        self._command: socket.socket | None = None
        self._data: socket.socket | None = None
        self._clients: dict[tuple[str, int], float] = {}  # address: when it was last heard [s, monotonic]
        self._ready: dict[tuple[str, int], float] = {}  # address: from when it gets frames [s, monotonic]
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._done = threading.Event()
        self._threads: list[threading.Thread] = []
        self._latest: bytes | None = None
        self._clients_seen = 0
        self._sent = 0
        self._passes = 0
        self._dropped: list[int] = []
        self.send_log: list[tuple[int, float]] | None = [] if log_sends else None

    # lifecycle ---------------------------------------------------------------------------------

    def start(self) -> NatNetServer:
        """Bind the command and data ports and start answering and streaming."""
        if self._command is not None:
            return self
        command_port, data_port = self._requested_ports
        sockets = []
        try:
            for port in (command_port, data_port):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(sock)
                sock.bind((self.host, port))
        except OSError as error:
            for sock in sockets:
                sock.close()
            raise MarkerDataError(
                f"url natnet://{self.host}:{command_port}?data={data_port}: cannot listen ({error.strerror or error}); "
                f"pick other ports, e.g. natnet://{self.host}:0?data=0 for free ones"
            ) from None
        self._command, self._data = sockets
        self._command.settimeout(POLL_S)
        self._data.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._threads = [
            threading.Thread(target=self._answer, name="natnet-server-commands", daemon=True),
            threading.Thread(target=self._stream, name="natnet-server-frames", daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        return self

    def close(self) -> None:
        """Stop both threads and close the sockets (idempotent)."""
        self._closing.set()
        for thread in self._threads:
            thread.join()
        self._threads = []
        for sock in (self._command, self._data):
            if sock is not None:
                sock.close()

    def __enter__(self) -> NatNetServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the recording has been sent through once (True), or `timeout` [s] passed (False)."""
        return self._done.wait(timeout)

    # what it is -------------------------------------------------------------------------------

    @property
    def command_port(self) -> int:
        """The bound command port (after start())."""
        return self._bound(self._command)

    @property
    def data_port(self) -> int:
        """The bound data port (after start())."""
        return self._bound(self._data)

    @property
    def url(self) -> str:
        """'natnet://HOST:COMMAND_PORT?data=DATA_PORT' of the running server."""
        return f"natnet://{self.host}:{self.command_port}?data={self.data_port}"

    @property
    def clients(self) -> list[tuple[str, int]]:
        """Addresses of the connected clients (their command sockets)."""
        with self._lock:
            return list(self._clients)

    @property
    def counts(self) -> NatNetServeCounts:
        """What was sent in the latest pass."""
        dropped = tuple(self._dropped)
        return NatNetServeCounts(len(self.data), self._sent, len(dropped), self._clients_seen, self._passes, dropped)

    @staticmethod
    def _bound(sock: socket.socket | None) -> int:
        if sock is None:
            raise MarkerDataError("NatNetServer: not started; call start() or use it as a context manager")
        return int(sock.getsockname()[1])

    # the command port -------------------------------------------------------------------------

    def _answer(self) -> None:
        sock = self._command
        assert sock is not None  # start() set it before starting this thread
        while not self._closing.is_set():
            try:
                message, address = sock.recvfrom(65536)
            except (TimeoutError, InterruptedError):
                continue
            except OSError:
                if self._closing.is_set():
                    return
                continue  # e.g. ECONNREFUSED from an earlier send: keep serving
            reply = self._reply(message, address)
            if reply is not None:
                try:
                    sock.sendto(reply, address)
                except OSError:
                    continue
            if message[:2] == NAT_CONNECT.to_bytes(2, "little"):  # after its server info: frames come only after it
                now = wallclock.monotonic()
                with self._lock:
                    if address not in self._clients:
                        self._clients_seen += 1
                        self._ready[address] = now + READY_S
                    self._clients[address] = now

    def _reply(self, message: bytes, address: tuple[str, int]) -> bytes | None:
        """The answer to one client message (None = no answer); refreshes and drops clients."""
        if len(message) < HEADER.size:
            return encode_packet(NAT_UNRECOGNIZED_REQUEST)
        message_id, _ = HEADER.unpack_from(message)
        now = wallclock.monotonic()
        with self._lock:
            if address in self._clients:
                self._clients[address] = now
                if message_id == NAT_REQUEST_MODELDEF:
                    self._ready[address] = min(self._ready[address], now)
            if message_id == NAT_DISCONNECT:
                self._clients.pop(address, None)
                self._ready.pop(address, None)
        if message_id == NAT_CONNECT:
            return encode_server_info(self.data_port, self.version)
        if message_id in (NAT_KEEPALIVE, NAT_DISCONNECT):
            return None
        if message_id == NAT_REQUEST_MODELDEF:
            return encode_model_definitions({self.set_name: self.names} if self.labelled else {}, self.version)
        if message_id == NAT_REQUEST_FRAMEOFDATA:
            return self._latest
        if message_id == NAT_REQUEST:
            command = message[HEADER.size :].split(b"\0", 1)[0].decode("utf-8", "replace").strip()
            if command == "FrameRate":
                return encode_packet(NAT_RESPONSE, struct.pack("<f", self.data.rate))
        return encode_packet(NAT_UNRECOGNIZED_REQUEST)

    def _live_clients(self) -> list[tuple[str, int]]:
        """The connected clients ready for frames, after dropping those silent for client_timeout."""
        now = wallclock.monotonic()
        with self._lock:
            for address in [a for a, seen in self._clients.items() if now - seen > self.client_timeout]:
                del self._clients[address]
                del self._ready[address]
            return [a for a in self._clients if self._ready[a] <= now]

    # the frames -------------------------------------------------------------------------------

    def frame_packet(self, k: int, stamp: int = 0) -> bytes:
        """The NAT_FRAMEOFDATA packet of frame k of the recording."""
        extra = None if self.unlabelled is None else self.unlabelled[k]
        markers, order = self.data.markers[k], self._order_rng
        sets, listed, points = frame_entries(markers, extra, self.set_name, self.labelled, self.stream_marker_sets, order)
        return encode_frame(k, float(self.data.times[k]), sets, listed, points, self.version, stamp)

    def _stream(self) -> None:
        sock, times = self._data, self.data.times
        assert sock is not None  # start() set it before starting this thread
        while not self._closing.is_set():
            if not self._live_clients():
                self._closing.wait(POLL_S)
                continue
            self._sent, self._dropped = 0, []
            start = wallclock.perf_counter()
            for k in range(len(times)):
                if self.realtime:
                    delay = start + (times[k] - times[0]) - wallclock.perf_counter()
                    if delay > 0 and self._closing.wait(delay):
                        return
                elif self._closing.is_set():
                    return
                clients = self._live_clients()
                if not clients:
                    break  # everyone left: wait for the next client and start again
                if self.loss and self._loss_rng.random() < self.loss:
                    self._dropped.append(k)
                    continue
                packet = self.frame_packet(k, wallclock.monotonic_ns())
                self._latest = packet
                if self.send_log is not None:
                    self.send_log.append((k, wallclock.monotonic()))
                for address in clients:
                    try:
                        sock.sendto(packet, address)
                    except OSError:  # a full buffer or a client gone: the frame is lost for it
                        pass
                self._sent += 1
            else:
                self._passes += 1
                self._done.set()
                return


def serve_natnet(
    url: str,
    data: MarkerData,
    realtime: bool = True,
    stop: threading.Event | None = None,
    loss: float = 0.0,
    seed: int = 0,
    ready: Callable[[NatNetServer], None] | None = None,
) -> NatNetServeCounts:
    """Serve `data` as a simulated Motive on url until one pass through it has been sent, or `stop` is set.

    Args:
        url: 'natnet://HOST[:COMMAND_PORT][?data=DATA_PORT]' to listen on (ports 1510 and 1511 by
            default; 0 picks a free one).
        data: The recording, labels = the model's marker names.
        realtime: Pace the frames at their timestamps.
        stop: Ends serving early when set.
        loss: Probability that a frame is not sent (for tests).
        seed: Seed of `loss`.
        ready: Called with the running server once it listens (e.g. to print `server.url`).

    Returns:
        What was sent (NatNetServeCounts).
    """
    address = parse_natnet_url(url)
    with NatNetServer(data, address.host, address.command_port, address.data_port, realtime=realtime, loss=loss, seed=seed) as server:
        if ready is not None:
            ready(server)
        while not server.wait(POLL_S):
            if stop is not None and stop.is_set():
                break
        return server.counts
