"""The marker-datagram sender (sources/udp_sender.py): every frame in order, the injected faults counted as sent."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import MarkerDataError
from artic_est.sources.sim import simulate
from artic_est.sources.udp import MalformedDatagram, UdpSource, decode_frame
from artic_est.sources.udp_sender import stream_markers

from conftest import INDEX_FINGER, assert_close


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.mark.timeout(60)
def test_simulate_stream_command_sends_paced_frames(finger: MarkerModel, capsys) -> None:
    source = UdpSource("udp://127.0.0.1:0", finger.marker_names, timeout=1.0, seconds=30)
    received = []
    listener = threading.Thread(target=lambda: received.extend(t for t, _ in source))
    with source:
        listener.start()
        code = main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.5", "--stream", source.url,
                     "--loss", "0.1", "--garbage", "0.1", "--format", "json"])  # fmt: skip
        listener.join(timeout=20)
    assert code == 0
    printed = capsys.readouterr().out
    assert f"to {source.url} (json)" in printed
    assert source.counts.received == len(received) > 0
    assert source.counts.malformed > 0 and source.counts.lost > 0
    assert np.all(np.diff(received) > 0)


@pytest.mark.timeout(20)
def test_what_is_sent_is_what_the_counts_say(finger: MarkerModel) -> None:
    """Read raw off a socket: the frames in order (each seq, time and marker as recorded), minus the dropped,
    plus duplicates, reorders and garbage, each as counted."""
    data, _ = simulate(finger, seconds=0.5, rate=200, occlusion=0.1, seed=5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.settimeout(0.5)
        counts = stream_markers(f"udp://127.0.0.1:{sock.getsockname()[1]}", data, realtime=False, loss=0.1, garbage=0.1,
                                duplicate=0.05, reorder=0.05, seed=3)  # fmt: skip
        datagrams = []
        while len(datagrams) < counts.datagrams:
            datagrams.append(sock.recv(65536))
    frames, malformed = [], 0
    for datagram in datagrams:
        try:
            frames.append(decode_frame(datagram, finger.marker_names))
        except MalformedDatagram:
            malformed += 1
    seqs = [seq for seq, _, _ in frames]
    assert counts.frames == len(data) and counts.sent == len(data) - counts.dropped == len(set(seqs))
    assert malformed == counts.garbage > 0 and len(frames) == counts.sent + counts.duplicated
    assert set(seqs) == set(range(len(data))) - set(counts.dropped_seqs) and counts.dropped > 0
    for seq, t, markers in frames:
        assert t == data.times[seq]
        assert np.array_equal(np.isnan(markers), np.isnan(data.markers[seq]))
        assert_close(markers[~np.isnan(markers)], data.markers[seq][~np.isnan(markers)], atol=0)


def test_a_probability_outside_0_1_is_refused_naming_the_argument(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=0.1, rate=100)
    with pytest.raises(MarkerDataError, match=r"^loss: 1\.5 is not a probability in \[0, 1\]$"):
        stream_markers("udp://127.0.0.1:9", data, loss=1.5)


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--stream", "udp://127.0.0.1"], "--stream: 'udp://127.0.0.1' is not a UDP address; write udp://HOST:PORT"),
        (["--stream", "udp://127.0.0.1:9", "--garbage", "1.5"], "--garbage: 1.5 is not a probability in [0, 1]"),
    ],
)
def test_the_simulate_command_names_its_flags_in_the_senders_errors(capsys, flags: list[str], says: str) -> None:
    assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.1", *flags]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith(f"error: {says}")  # after a first run's "compiling" notice
