"""Live sources and simulated senders by URL: udp://, lsl://, qtm://, natnet://.

Every live source iterates (t [s], markers (M, 3) [m] in model order, NaN = missing) — or with
`unlabelled` (t, points (K, 3)) — and has `labels`, `rate`, `url`, `counts` (with `summary()`),
`labelled`, `close()` and a context manager. The vendor packages (pylsl, qtm-rt, natnet) are the
`live` extra; a source whose package is missing says so in one line. The estimate publishers by URL
are `artic_est.publish.live`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import MarkerData

SOURCES = ("udp://HOST:PORT", "lsl://name=NAME", "lsl://type=TYPE", "qtm://HOST[:PORT]", "natnet://HOST[:PORT]")


class LiveSource(Protocol):
    """What `open_source` returns (UdpSource, LslSource, QtmSource, NatNetSource)."""

    labels: tuple[str, ...]
    rate: float
    url: str
    labelled: bool
    counts: Any

    def __iter__(self) -> Iterator[tuple[float, npt.NDArray[np.float64]]]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Any: ...

    def __exit__(self, *exc: object) -> None: ...


def scheme(url: str, what: str, valid: Sequence[str]) -> str:
    """The URL's scheme ('udp', 'lsl', 'qtm', 'natnet') if `valid` has it, else a one-line MarkerDataError listing them."""
    name = url.partition("://")[0] if "://" in url else ""
    if name not in {v.partition("://")[0] for v in valid}:
        raise MarkerDataError(f"{what}: {url!r} is not a live address; write one of {', '.join(valid)}")
    return name


def open_source(
    url: str,
    labels: Sequence[str],
    timeout: float = 10.0,
    seconds: float | None = None,
    stop: threading.Event | None = None,
    unlabelled: bool = False,
    resolve_timeout: float = 5.0,
    lsl_order: str = "xml",
) -> LiveSource:
    """The live source at url (listening, resolved or connected), for the model's marker labels.

    Args:
        url: One of `SOURCES`.
        labels: The model's marker names, in model order.
        timeout: No frame for this long ends the stream [s].
        seconds: End the stream this long after opening [s]; None = no limit.
        stop: Ends the stream when set (e.g. from a signal handler).
        unlabelled: Points without labels (any order and count): each frame yields its visible points.
        resolve_timeout: lsl:// only: how long to look for the stream [s].
        lsl_order: lsl:// only: "model" takes a stream without channel metadata in model order.
    """
    kind = scheme(url, "url", SOURCES)
    common: dict[str, Any] = {"timeout": timeout, "seconds": seconds, "stop": stop, "unlabelled": unlabelled}
    if kind == "udp":
        from .udp import UdpSource

        return UdpSource(url, labels, **common)
    if kind == "lsl":
        from .lsl import LslSource

        return LslSource(url, labels, resolve_timeout=resolve_timeout, order=lsl_order, **common)
    if kind == "qtm":
        from .qtm import QtmSource

        return QtmSource(url, labels, **common)
    from .natnet import NatNetSource

    return NatNetSource(url, labels, **common)


def serve_recording(
    url: str, data: MarkerData, stop: threading.Event | None = None, on_listening: Callable[[str], None] | None = None, **udp: Any
) -> str:
    """Send a recording live, paced in real time, as the device at url would: returns one line saying what was sent.

    udp:// sends datagrams to a receiver (`udp` options: fmt, loss, garbage, seed; see
    `udp_sender.stream_markers`); lsl:// opens an outlet; qtm:// and natnet:// serve it as a simulated
    QTM or Motive that a client connects to (`on_listening(url)` once it listens).
    """
    kind = scheme(url, "url", SOURCES)
    if kind == "udp":
        from .udp_sender import stream_markers

        sent = stream_markers(url, data, realtime=True, stop=stop, **udp)
        return f"sent {sent.sent} of {sent.frames} frames in {sent.datagrams} datagrams: {sent.dropped} dropped, {sent.garbage} garbage"
    if kind == "lsl":
        from .lsl_sender import stream_lsl

        if on_listening is not None:
            on_listening(url)
        pushed = stream_lsl(url, data, realtime=True, stop=stop)
        return f"pushed {pushed.sent} of {pushed.frames} frames" + ("" if pushed.consumer else " (no consumer connected)")
    if kind == "qtm":
        from .qtm_server import serve_qtm

        served = serve_qtm(url, data, realtime=True, stop=stop, on_listening=on_listening)
        return "no client asked for frames" if served is None else f"served {served.sent} of {served.frames} frames"
    from .natnet_server import serve_natnet

    counts = serve_natnet(url, data, realtime=True, stop=stop, ready=None if on_listening is None else lambda s: on_listening(s.url))
    return f"served {counts.sent} of {counts.frames} frames to {counts.clients} client(s)"
