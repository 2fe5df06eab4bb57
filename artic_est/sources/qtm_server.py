"""A simulated Qualisys Track Manager: QTM's real-time (RT) protocol over TCP, serving a recording.

`QtmServer` plays a `MarkerData` to QTM RT clients (`QtmSource`, Qualisys' own `qtm-rt` package, any
RT SDK), so that live tracking can be tried, and tested, without a Qualisys system::

    artic-est simulate --config model.yaml --stream qtm://127.0.0.1:22223    # the simulated QTM
    artic-est track --config model.yaml --source qtm://127.0.0.1             # in another shell

What it implements of the RT protocol, version 1.25 (1.8 to 1.25 accepted, same formats), little-endian
over TCP (QTM's little-endian port is 22223), in packets framed as `qtm_protocol` says; a client's
connection is a `qtm_session.ClientSession`. Commands are case-insensitive::

    (on connect)          -> Command "QTM RT Interface connected"
    Version 1.xx          -> Command "Version set to 1.xx", or Error "Version NOT supported"
    QTMVersion, ByteOrder -> Command "QTM Version is ...", "Byte order is little endian"
    GetState              -> Event: Connected (1), or RTfromFileStopped (9) once a stream has played out
    GetParameters ...     -> XML <QTM_Parameters_Ver_1.xx> with <General> (Frequency [Hz], Capture_Time [s])
                             for "general" or "all", <The_3D> (Labels, one <Label><Name> per marker in
                             column order) for "3d" or "all"; other parameter groups are left out
    GetCurrentFrame c...  -> one Data packet: the frame the client's stream is at (the first before
                             streaming), or NoMoreData once the stream has played out
    StreamFrames AllFrames|Frequency:n|FrequencyDivisor:n c...
                          -> Data packets of the recording from its first frame, paced at its timestamps
                             (`realtime`), then Event RTfromFileStopped (9) and NoMoreData
    StreamFrames Stop     -> (no answer) the stream stops
    anything else         -> Error "Parse error", or "... is not supported by the simulated QTM" for
                             QTM commands it does not simulate (control, capture, UDP streaming, XML)

A Data packet's body: int64 timestamp [µs], uint32 frame number, uint32 component count, then per
component uint32 size (its 8-byte header included) and uint32 type, and::

    3D (1)             uint32 marker count, uint16 2D drop rate, uint16 out-of-sync rate (both 0),
                       per label float32 x, y, z [mm] (NaN, NaN, NaN = not seen this frame)
    3DRes (9)          as 3D, each marker followed by a float32 residual [mm] (0; NaN when not seen)
    3DNoLabels (2)     as 3D but only the markers seen, each float32 x, y, z [mm] and a uint32 id
                       (the marker's column + 1, stable over the recording), in column order or
                       shuffled per frame (`shuffle`)
    3DNoLabelsRes (10) as 3DNoLabels with a float32 residual after the id

Frame numbers are the frame index + 1; timestamps are the recording's times [µs], or `clock()` [µs]
when the frame is sent (like QTM's external timestamps; used to measure latency). Each client has its
own playback: each StreamFrames plays the recording from its first frame. The connection stays open
after a stream has played out, until the client closes it (or the server is closed). A client that
sends no Version command gets the 1.25 formats too (a real QTM would speak version 1.0).
"""

from __future__ import annotations

import socket
import threading
import time as wallclock
from collections.abc import Callable
from xml.sax.saxutils import escape

import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData
from .qtm_protocol import COMPONENT_HEADER, DATA_HEADER, MARKER_COUNT, PACKET_DATA, RT_VERSION, packet, parse_qtm_url
from .qtm_session import ClientSession, ServedStream

POLL_S = 0.05
"""How often the server's threads check for close() [s]."""
LINGER_S = 2.0
"""serve_qtm: how long the client may stay connected after its stream has played out [s]."""


class QtmServer:
    """A simulated QTM serving one recording over the RT protocol (see the module doc).

    Use as a context manager, or start() and close(). Clients may connect any number of times; each
    gets its own playback.

    Args:
        data: The recording: labels, rate and frames [m] (sent in [mm]).
        host: Address to listen on.
        port: TCP port; 0 picks a free one (see `port` and `url` after start()).
        realtime: Pace frames at their timestamps; False sends them as fast as the client reads.
        loss: Probability that a frame is not sent (a gap in the frame numbers; for tests).
        shuffle: Send the 3DNoLabels points of each frame in a random order (for tests).
        seed: Seed of `loss` and `shuffle`.
        clock: Timestamp source [s], read when each frame is sent; None = the recording's times.

    Attributes:
        streams: A ServedStream per StreamFrames received, in order.
        ended: Set when a stream has played to its end.
    """

    def __init__(
        self,
        data: MarkerData,
        host: str = "127.0.0.1",
        port: int = 0,
        realtime: bool = True,
        loss: float = 0.0,
        shuffle: bool = False,
        seed: int = 0,
        clock: Callable[[], float] | None = None,
    ) -> None:
        if not 0 <= loss <= 1:
            raise MarkerDataError(f"loss: {loss} is not a probability in [0, 1]")
        self.data = data
        self.host, self.port = host, port
        self.realtime, self.loss, self.shuffle, self.seed, self.clock = realtime, loss, shuffle, seed, clock
        self.streams: list[ServedStream] = []
        self.ended = threading.Event()
        self._mm = np.ascontiguousarray(data.markers * 1000.0, dtype="<f4")  # (T, M, 3) [mm], NaN = missing
        self._seen = ~np.isnan(self._mm).any(axis=2)  # (T, M)
        self._timestamps_us = np.round(data.times * 1e6).astype(np.int64)  # (T,)
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._clients: set[ClientSession] = set()
        self._lock = threading.Lock()
        self._closed = threading.Event()

    @property
    def url(self) -> str:
        """'qtm://HOST:PORT' to give a client."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"qtm://{host}:{self.port}"

    @property
    def connected(self) -> int:
        """Clients connected now."""
        with self._lock:
            return len(self._clients)

    def start(self) -> QtmServer:
        """Listen and serve in background threads; returns self."""
        listener = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((self.host, self.port))
            listener.listen(8)
        except OSError as error:
            listener.close()
            raise MarkerDataError(
                f"url {self.url}: cannot listen ({error.strerror or error}); pick another port, or close the program using it"
            ) from None
        listener.settimeout(POLL_S)
        self._listener = listener
        self.port = listener.getsockname()[1]
        self._spawn(self._accept, "qtm-server accept", listener)
        return self

    def close(self) -> None:
        """Stop serving: close the listener and every client connection, join the threads."""
        self._closed.set()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            client.hang_up()
        for thread in list(self._threads):
            if thread is not threading.current_thread():
                thread.join(timeout=5)
        if self._listener is not None:
            self._listener.close()

    def __enter__(self) -> QtmServer:
        return self.start() if self._listener is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _spawn(self, target: Callable[..., None], name: str, *args: object) -> threading.Thread:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        with self._lock:
            self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()
        return thread

    def _accept(self, listener: socket.socket) -> None:
        while not self._closed.is_set():
            try:
                sock, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # one packet per frame, sent at once
            client = ClientSession(self, sock)
            with self._lock:
                self._clients.add(client)
            self._spawn(client.serve, "qtm-server client")

    def _forget(self, client: ClientSession) -> None:
        with self._lock:
            self._clients.discard(client)

    # packets --------------------------------------------------------------------------------------

    def parameters_xml(self, groups: list[str], version: str = RT_VERSION) -> str:
        """The GetParameters answer for the parameter groups asked ("all", "general", "3d"; others left out)."""
        groups = [g.lower() for g in groups] or ["all"]
        parts = [f"<QTM_Parameters_Ver_{version}>"]
        if "all" in groups or "general" in groups:
            duration = float(self.data.times[-1] - self.data.times[0]) if len(self.data) else 0.0
            parts += ["<General>", f"<Frequency>{round(self.data.rate)}</Frequency>", f"<Capture_Time>{duration:.6f}</Capture_Time>",
                      "</General>"]  # fmt: skip
        if "all" in groups or "3d" in groups:
            parts += ["<The_3D>", "<AxisUpwards>+Z</AxisUpwards>", "<CalibrationTime>2026-01-01 00:00:00</CalibrationTime>",
                      f"<Labels>{len(self.data.labels)}</Labels>"]  # fmt: skip
            for name in self.data.labels:
                parts += ["<Label>", f"<Name>{escape(name)}</Name>", "<RGBColor>65280</RGBColor>",
                          "<Trajectory_Type>Measured</Trajectory_Type>", "</Label>"]  # fmt: skip
            parts += ["<Bones/>", "</The_3D>"]
        parts.append(f"</QTM_Parameters_Ver_{version}>")
        return "\n".join(parts)

    def data_packet(self, k: int, components: list[int], rng: np.random.Generator | None = None) -> bytes:
        """The Data packet of frame k with the given component types (1, 2, 9, 10)."""
        mm, seen = self._mm[k], self._seen[k]
        timestamp = round(self.clock() * 1e6) if self.clock is not None else int(self._timestamps_us[k])
        bodies = []
        for kind in components:
            if kind in (1, 9):  # 3D, 3DRes: every label, in order
                if kind == 1:
                    points = mm.tobytes()
                else:
                    rows = np.empty((len(mm), 4), dtype="<f4")
                    rows[:, :3] = mm
                    rows[:, 3] = np.where(seen, 0.0, np.nan)
                    points = rows.tobytes()
                count = len(mm)
            else:  # 3DNoLabels, 3DNoLabelsRes: the markers seen, with ids
                index = np.flatnonzero(seen)
                if self.shuffle and rng is not None:
                    index = rng.permutation(index)
                fields = [("xyz", "<f4", (3,)), ("id", "<u4")] + ([("residual", "<f4")] if kind == 10 else [])
                records = np.zeros(len(index), dtype=np.dtype(fields))  # residual 0
                records["xyz"] = mm[index]
                records["id"] = index + 1
                points, count = records.tobytes(), len(index)
            body = MARKER_COUNT.pack(count, 0, 0) + points
            bodies.append(COMPONENT_HEADER.pack(COMPONENT_HEADER.size + len(body), kind) + body)
        return packet(PACKET_DATA, DATA_HEADER.pack(timestamp, k + 1, len(bodies)) + b"".join(bodies))


def serve_qtm(
    url: str,
    data: MarkerData,
    realtime: bool = True,
    stop: threading.Event | None = None,
    on_listening: Callable[[str], None] | None = None,
    loss: float = 0.0,
    seed: int = 0,
) -> ServedStream | None:
    """Serve `data` as a simulated QTM at url until it has played out for one client, or `stop` is set.

    After the recording has played out, the client has `LINGER_S` to stop streaming and disconnect
    before the server closes.

    Args:
        url: 'qtm://HOST[:PORT]' to listen on (port 22223 by default; 0 = a free port).
        data: The recording.
        realtime: Pace frames at their timestamps; False sends as fast as the client reads.
        stop: Ends serving early when set (e.g. from a signal handler).
        on_listening: Called with the url ('qtm://HOST:PORT') once the server listens.
        loss: Probability that a frame is not sent (for tests).
        seed: Seed of `loss`.

    Returns:
        The stream that played out (or the last one started, None if no client asked for frames).
    """
    host, port = parse_qtm_url(url)
    stop = stop if stop is not None else threading.Event()
    with QtmServer(data, host, port, realtime=realtime, loss=loss, seed=seed) as server:
        if on_listening is not None:
            on_listening(server.url)
        while not stop.is_set() and not server.ended.wait(POLL_S):
            pass
        deadline = wallclock.monotonic() + LINGER_S
        while not stop.is_set() and server.connected and wallclock.monotonic() < deadline:
            stop.wait(POLL_S)
    ended = [s for s in server.streams if s.ended]
    return ended[0] if ended else (server.streams[-1] if server.streams else None)
