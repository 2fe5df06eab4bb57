"""Live sources and senders by URL (sources/live.py): each scheme opens its own source, a bad URL lists the valid ones."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources.live import SOURCES, open_source, scheme, serve_recording
from artic_est.sources.udp import UdpSource, decode_frame

from recordings import recording


@pytest.mark.parametrize(
    ("url", "name"), [("udp://127.0.0.1:1", "udp"), ("lsl://name=x", "lsl"), ("qtm://h", "qtm"), ("natnet://h", "natnet")]
)
def test_the_scheme_of_each_source(url: str, name: str) -> None:
    assert scheme(url, "--source", SOURCES) == name


@pytest.mark.parametrize("url", ["trial.c3d", "tcp://127.0.0.1:1", "UDP://127.0.0.1:1", ""])
def test_a_url_of_no_live_scheme_lists_the_valid_ones(url: str) -> None:
    with pytest.raises(MarkerDataError) as error:
        open_source(url, ["a"])
    assert str(error.value) == f"url: {url!r} is not a live address; write one of {', '.join(SOURCES)}"


@pytest.mark.timeout(20)
def test_open_source_gives_the_schemes_source_with_the_options() -> None:
    stop = threading.Event()
    with open_source("udp://127.0.0.1:0", ["a", "b"], timeout=0.25, seconds=3.0, stop=stop, unlabelled=True) as source:
        assert isinstance(source, UdpSource)
        assert source.labels == ("a", "b") and not source.labelled
        assert list(source) == []  # no sender: ends after the idle timeout


@pytest.mark.timeout(20)
def test_serve_recording_over_udp_sends_every_frame_and_says_so() -> None:
    data = recording(n_frames=30, rate=200.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(5)
        line = serve_recording(f"udp://127.0.0.1:{sock.getsockname()[1]}", data)
        frames = [decode_frame(sock.recv(65536), data.labels) for _ in range(len(data))]
    assert line == f"sent {len(data)} of {len(data)} frames in {len(data)} datagrams: 0 dropped, 0 garbage"
    assert [seq for seq, _, _ in frames] == list(range(len(data)))
    assert all(np.array_equal(markers, data.markers[k], equal_nan=True) for k, (_, _, markers) in enumerate(frames))
    with pytest.raises(MarkerDataError, match=r"^url: 'x://y' is not a live address"):
        serve_recording("x://y", data)
