"""A recording sent live as marker datagrams (`sources.udp`'s protocol), with fault injection for tests.

`stream_markers` is the sender of ``artic-est simulate --stream udp://HOST:PORT``: one datagram per
frame, paced at the recording's timestamps, and on request frames dropped, duplicated, reordered or
followed by malformed datagrams, so that `UdpSource`'s counting can be tested against what was sent.
"""

from __future__ import annotations

import json
import socket
import threading
import time as wallclock
from dataclasses import dataclass

import numpy as np

from ..errors import MarkerDataError
from .base import MarkerData
from .udp import FRAME_HEADER, FRAME_MAGIC, encode_frame, parse_udp_url


@dataclass(frozen=True)
class StreamCounts:
    """What `stream_markers` sent.

    Attributes:
        frames: Marker frames of the recording.
        sent: Marker frames sent (frames - dropped).
        dropped: Frames deliberately not sent (`loss`).
        duplicated: Frames sent twice (`duplicate`).
        reordered: Frames sent after their successor (`reorder`).
        garbage: Malformed datagrams sent (`garbage`).
        datagrams: Every datagram sent.
        dropped_seqs: The sequence numbers dropped.
    """

    frames: int
    sent: int
    dropped: int
    duplicated: int
    reordered: int
    garbage: int
    datagrams: int
    dropped_seqs: tuple[int, ...] = ()


def _garbage(rng: np.random.Generator, frame: bytes, n_markers: int) -> bytes:
    """A malformed datagram: random bytes, a truncated frame, a wrong marker count or broken JSON."""
    kind = int(rng.integers(5))
    if kind == 0:
        return bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)).replace(b"AEM1", b"AEMX")
    if kind == 1:
        return frame[: int(rng.integers(1, len(frame)))]
    if kind == 2:
        return FRAME_HEADER.pack(FRAME_MAGIC, 0, 0.0, n_markers + 1) + b"\0" * 24 * (n_markers + 1)
    if kind == 3:
        return b'{"seq": 1, "t": 0.0, "markers": [[0, 0'
    return json.dumps({"seq": 1, "t": 0.0, "markers": [[0.0, 0.0, 0.0]] * (n_markers + 2)}).encode()


def stream_markers(
    url: str,
    data: MarkerData,
    fmt: str = "binary",
    realtime: bool = True,
    loss: float = 0.0,
    garbage: float = 0.0,
    duplicate: float = 0.0,
    reorder: float = 0.0,
    seed: int = 0,
    stop: threading.Event | None = None,
) -> StreamCounts:
    """Send a recording to url, one datagram per frame, paced at its timestamps (real time).

    Args:
        url: 'udp://HOST:PORT' of the receiver.
        data: The frames (markers in the receiver's order); sequence numbers are the frame indices.
        fmt: "binary", "json" or "json-names".
        realtime: Pace frames at their timestamps; False sends as fast as possible.
        loss: Probability that a frame is not sent (for tests).
        garbage: Probability that a malformed datagram follows a frame (for tests).
        duplicate: Probability that a frame is sent twice (for tests).
        reorder: Probability that a frame is held and sent after the next one (for tests).
        seed: Seed of the injections.
        stop: Ends the stream early when set.
    """
    for name, p in (("loss", loss), ("garbage", garbage), ("duplicate", duplicate), ("reorder", reorder)):
        if not 0 <= p <= 1:
            raise MarkerDataError(f"{name}: {p} is not a probability in [0, 1]")
    host, port = parse_udp_url(url)
    rng = np.random.default_rng(seed)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    n_markers = data.markers.shape[1]
    dropped: list[int] = []
    sent = duplicated = reordered = junk = datagrams = 0
    held: bytes | None = None
    start = wallclock.perf_counter()
    try:
        for k, (t, frame) in enumerate(data):
            if stop is not None and stop.is_set():
                break
            if realtime:
                delay = start + (t - data.times[0]) - wallclock.perf_counter()
                if delay > 0:
                    wallclock.sleep(delay)
            if rng.random() < loss:
                dropped.append(k)
                continue
            message = encode_frame(k, t, frame, fmt, data.labels)
            out = [message]
            if rng.random() < duplicate:
                out.append(message)
                duplicated += 1
            elif held is None and k + 1 < len(data) and rng.random() < reorder:
                held = message  # sent after the next frame
                reordered += 1
                sent += 1
                continue
            if held is not None:
                out.append(held)
                held = None
            if rng.random() < garbage:
                out.append(_garbage(rng, message, n_markers))
                junk += 1
            for datagram in out:
                sock.sendto(datagram, (host, port))
            datagrams += len(out)
            sent += 1
        if held is not None:
            sock.sendto(held, (host, port))
            datagrams += 1
    finally:
        sock.close()
    return StreamCounts(len(data), sent, len(dropped), duplicated, reordered, junk, datagrams, tuple(dropped))
