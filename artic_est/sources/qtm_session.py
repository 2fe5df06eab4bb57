"""One client's connection to the simulated QTM (`qtm_server.QtmServer`): its commands answered, its stream played.

A thread per connection reads the client's packets and answers each (the commands are listed in
`qtm_server`'s doc); StreamFrames starts a second thread that plays the recording to it, paced at
its timestamps, until its end, StreamFrames Stop, or the client leaves. The session works with its
server's internals (lock, threads, the closing flag): the two are one simulation, split in two files.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time as wallclock
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .qtm_protocol import (
    COMPONENTS,
    EVENT_CONNECTED,
    EVENT_RT_FROM_FILE_STOPPED,
    HEADER,
    PACKET_COMMAND,
    PACKET_ERROR,
    PACKET_EVENT,
    PACKET_NO_MORE_DATA,
    PACKET_XML,
    RT_VERSION,
    packet,
    text_packet,
)

if TYPE_CHECKING:
    from .qtm_server import QtmServer

OLDEST_MINOR = 8
"""Oldest RT protocol version accepted: 1.8 (qtm-rt's oldest)."""
WELCOME = "QTM RT Interface connected"
UNSUPPORTED = {"takecontrol", "releasecontrol", "new", "close", "start", "stop", "load", "save", "loadproject",
               "trig", "setqtmevent", "event", "calibrate", "getcapturec3d", "getcaptureqtm", "led", "quit"}  # fmt: skip
"""QTM commands the simulation answers with "not supported" rather than "Parse error"."""
MAX_PACKET = 1 << 20
"""Largest command packet accepted from a client [bytes]; larger ones end the connection."""


@dataclass
class ServedStream:
    """One StreamFrames of one client (mutable, updated while it plays).

    Attributes:
        frames: Frames in the recording.
        sent: Data packets sent.
        dropped: Frame indices deliberately not sent (`loss`), or skipped by a frequency divisor.
        ended: The recording played to its end (False when the client stopped it or left).
    """

    frames: int
    sent: int = 0
    dropped: list[int] = field(default_factory=list)
    ended: bool = False


class ClientSession:
    """One connection: a thread reading commands, and one streaming frames while asked to."""

    def __init__(self, server: QtmServer, sock: socket.socket) -> None:
        self.server, self.sock = server, sock
        self.version = RT_VERSION
        self.position = 0  # the frame the stream is at
        self.played_out = False
        self._send_lock = threading.Lock()
        self._stream_stop = threading.Event()
        self._streamer: threading.Thread | None = None

    def send(self, data: bytes) -> None:
        with self._send_lock:
            self.sock.sendall(data)

    def hang_up(self) -> None:
        self._stream_stop.set()
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)

    def serve(self) -> None:
        buffer = b""
        try:
            self.send(text_packet(PACKET_COMMAND, WELCOME))
            while not self.server._closed.is_set():
                chunk = self.sock.recv(65536)
                if not chunk:
                    break
                buffer += chunk
                while len(buffer) >= HEADER.size:
                    size, kind = HEADER.unpack_from(buffer)
                    if size < HEADER.size or size > MAX_PACKET:
                        return
                    if len(buffer) < size:
                        break
                    body, buffer = buffer[HEADER.size : size], buffer[size:]
                    self.handle(kind, body.rstrip(b"\0").decode("ascii", "replace").strip())
        except OSError:
            pass
        finally:
            self.stop_stream()
            self.server._forget(self)
            with contextlib.suppress(OSError):
                self.sock.close()

    def handle(self, kind: int, text: str) -> None:
        """Answer one packet from the client."""
        if kind == PACKET_XML:
            self.send(text_packet(PACKET_ERROR, "Setting parameters is not supported by the simulated QTM"))
            return
        if kind != PACKET_COMMAND:
            self.send(text_packet(PACKET_ERROR, "Parse error"))
            return
        words = text.split()
        command = words[0].lower() if words else ""
        args = words[1:]
        if command == "version":
            major, _, minor = (args[0] if args else "").partition(".")
            if major == "1" and minor.isdigit() and OLDEST_MINOR <= int(minor) <= int(RT_VERSION.split(".")[1]):
                self.version = f"1.{int(minor)}"
                self.send(text_packet(PACKET_COMMAND, f"Version set to {self.version}"))
            else:
                self.send(text_packet(PACKET_ERROR, "Version NOT supported"))
        elif command == "qtmversion":
            self.send(text_packet(PACKET_COMMAND, "QTM Version is artic-est simulated QTM (RT protocol 1.25)"))
        elif command == "byteorder":
            self.send(text_packet(PACKET_COMMAND, "Byte order is little endian"))
        elif command == "getstate":
            self.send(packet(PACKET_EVENT, bytes([EVENT_RT_FROM_FILE_STOPPED if self.played_out else EVENT_CONNECTED])))
        elif command == "getparameters":
            self.send(text_packet(PACKET_XML, self.server.parameters_xml(args, self.version)))
        elif command == "getcurrentframe":
            components = self.components(args)
            if components is not None:
                if self.played_out or self.position >= len(self.server.data):
                    self.send(packet(PACKET_NO_MORE_DATA))
                else:
                    self.send(self.server.data_packet(self.position, components))
        elif command == "streamframes":
            self.stream_command(args)
        elif command in UNSUPPORTED:
            self.send(text_packet(PACKET_ERROR, f"{words[0]} is not supported by the simulated QTM"))
        else:
            self.send(text_packet(PACKET_ERROR, "Parse error"))

    def components(self, names: list[str]) -> list[int] | None:
        """Component types of the names asked, or None after sending an Error."""
        unknown = [n for n in names if n.lower() not in COMPONENTS]
        if not names or unknown:
            served = ", ".join(COMPONENTS)
            message = f"{', '.join(unknown)} not supported by the simulated QTM (it serves {served})" if unknown else "Parse error"
            self.send(text_packet(PACKET_ERROR, message))
            return None
        return [COMPONENTS[n.lower()] for n in names]

    def stream_command(self, args: list[str]) -> None:
        """StreamFrames: Stop, or a rate and components."""
        rate = args[0].lower() if args else ""
        if rate == "stop":
            self.stop_stream()
            return
        divisor = 1
        kind, _, value = rate.partition(":")
        if kind in ("frequency", "frequencydivisor") and value.isdigit() and int(value) > 0:
            divisor = int(value) if kind == "frequencydivisor" else max(1, round(self.server.data.rate / int(value)))
        elif rate != "allframes":
            self.send(text_packet(PACKET_ERROR, "Parse error"))
            return
        if any(a.lower().startswith("udp") for a in args[1:]):
            self.send(text_packet(PACKET_ERROR, "UDP streaming is not supported by the simulated QTM; stream over TCP"))
            return
        components = self.components(args[1:])
        if components is None:
            return
        self.stop_stream()
        self._stream_stop = threading.Event()
        stats = ServedStream(len(self.server.data))
        with self.server._lock:
            self.server.streams.append(stats)
        self._streamer = self.server._spawn(self.stream, "qtm-server stream", components, divisor, stats, self._stream_stop)

    def stop_stream(self) -> None:
        self._stream_stop.set()
        streamer = self._streamer
        if streamer is not None and streamer is not threading.current_thread():
            streamer.join(timeout=5)
        self._streamer = None

    def stream(self, components: list[int], divisor: int, stats: ServedStream, stop: threading.Event) -> None:
        server = self.server
        times = server.data.times
        loss_rng = np.random.default_rng(server.seed)
        shuffle_rng = np.random.default_rng([server.seed, 1])
        self.played_out = False
        start = wallclock.perf_counter()
        try:
            for k in range(len(times)):
                self.position = k
                if server.realtime:
                    delay = start + (times[k] - times[0]) - wallclock.perf_counter()
                    if delay > 0 and stop.wait(delay):
                        return
                if stop.is_set():
                    return
                if k % divisor or (server.loss > 0 and loss_rng.random() < server.loss):
                    stats.dropped.append(k)
                    continue
                self.send(server.data_packet(k, components, shuffle_rng))
                stats.sent += 1
            self.position = len(times)
            self.played_out = stats.ended = True
            self.send(packet(PACKET_EVENT, bytes([EVENT_RT_FROM_FILE_STOPPED])) + packet(PACKET_NO_MORE_DATA))
            server.ended.set()
        except OSError:  # the client left
            return
