"""Live UDP (sources/udp.py): datagram layouts, counting of lost / late / duplicate / malformed, tracking over loopback."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import MarkerDataError
from artic_est.publish.udp import decode_estimate
from artic_est.sources.sim import simulate
from artic_est.sources.udp import MalformedDatagram, UdpSource, decode_frame, encode_frame, parse_udp_url
from artic_est.sources.udp_sender import stream_markers
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import filter_recording, filter_source, tracking_errors

from conftest import INDEX_FINGER, ROOT, assert_close

LABELS = ("a", "b", "c")
SETTLE_S = 0.2  # the filter's convergence from its first-frame IK


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def _frame(seed: int = 0) -> np.ndarray:
    markers = np.random.default_rng(seed).normal(size=(3, 3))
    markers[1] = np.nan
    return markers


@pytest.mark.parametrize("fmt", ["binary", "json", "json-names"])
def test_frame_round_trip(fmt: str) -> None:
    markers = _frame()
    seq, t, decoded = decode_frame(encode_frame(7, 0.125, markers, fmt, LABELS), LABELS)
    assert (seq, t) == (7, 0.125)
    assert np.isnan(decoded[1]).all()
    assert_close(decoded[[0, 2]], markers[[0, 2]], atol=0)


def test_binary_layout_is_the_documented_one() -> None:
    markers = _frame()
    datagram = encode_frame(0xFFFFFFFF, 1.5, markers)
    assert datagram[:4] == b"AEM1" and len(datagram) == 20 + 3 * 24
    assert int.from_bytes(datagram[4:8], "little") == 0xFFFFFFFF
    assert np.frombuffer(datagram[8:16], "<f8")[0] == 1.5
    assert int.from_bytes(datagram[16:20], "little") == 3
    assert_close(np.frombuffer(datagram[20:], "<f8").reshape(3, 3)[0], markers[0], atol=0)


def test_json_by_name_ignores_unknown_names_and_misses_absent_ones() -> None:
    message = json.dumps({"seq": 3, "t": 0.5, "markers": {"c": [1, 2, 3], "zz": [0, 0, 0], "a": None}}).encode()
    _, _, markers = decode_frame(message, LABELS)
    assert np.isnan(markers[:2]).all()
    assert_close(markers[2], [1, 2, 3], atol=0)


MALFORMED = [
    b"",
    b"AEM1",
    b"XXXX" + bytes(80),
    encode_frame(1, 0.0, np.zeros((4, 3))),  # wrong marker count
    encode_frame(1, 0.0, np.zeros((3, 3)))[:-1],  # truncated
    encode_frame(1, float("inf"), np.zeros((3, 3))),
    encode_frame(1, 0.0, np.full((3, 3), np.inf)),
    b'{"seq": 1, "t": 0.0}',
    b'{"seq": -1, "t": 0.0, "markers": [null, null, null]}',
    b'{"seq": true, "t": 0.0, "markers": [null, null, null]}',
    b'{"seq": 1, "t": "now", "markers": [null, null, null]}',
    b'{"seq": 1, "t": 0.0, "markers": [[1, 2], null, null]}',
    b'{"seq": 1, "t": 0.0, "markers": [["x", 2, 3], null, null]}',
    b'{"seq": 1, "t": 0.0, "markers": 5}',
    b"[1, 2, 3]",
    b"{\xff\xfe",
]


@pytest.mark.parametrize("datagram", MALFORMED)
def test_malformed_datagrams_raise_malformed(datagram: bytes) -> None:
    with pytest.raises(MalformedDatagram):
        decode_frame(datagram, LABELS)


def _send_all(url: str, datagrams) -> None:
    host, port = parse_udp_url(url)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in datagrams:
            sock.sendto(datagram, (host, port))


@pytest.mark.timeout(20)
def test_source_counts_and_skips_without_crashing() -> None:
    source = UdpSource("udp://127.0.0.1:0", LABELS, timeout=0.3)
    frame = np.zeros((3, 3))
    seqs_and_times = [(0, 0.0), (1, 0.01), (1, 0.01), (3, 0.03), (2, 0.02), (5, 0.05), (6, 0.04), (7, 0.07)]
    datagrams = [encode_frame(s, t, frame) for s, t in seqs_and_times] + MALFORMED
    with source:
        _send_all(source.url, datagrams)
        times = [t for t, _ in source]
    counts = source.counts
    assert times == [0.0, 0.01, 0.03, 0.05, 0.07]  # 1 duplicate, 2 and 6 late (seq / timestamp backwards)
    assert (counts.received, counts.duplicate, counts.late, counts.malformed) == (5, 1, 2, len(MALFORMED))
    assert counts.lost == 1  # seq 4 never came; the late 2 and 6 did arrive
    assert counts.datagrams == len(datagrams)


@pytest.mark.timeout(60)
def test_loopback_tracking_with_loss_and_garbage(finger: MarkerModel) -> None:
    """Sender and tracker on loopback: every datagram accounted for, estimates close to the truth."""
    data, truth = simulate(finger, seconds=1.5, rate=480, noise=0.003, seed=3)
    source = UdpSource("udp://127.0.0.1:0", finger.marker_names, timeout=1.0, seconds=30)
    sent = {}
    sender = threading.Thread(
        target=lambda: sent.update(
            counts=stream_markers(source.url, data, loss=0.05, garbage=0.05, duplicate=0.02, reorder=0.02, seed=1)
        )
    )
    with source:
        sender.start()
        track, _ = filter_source(finger, source)
        sender.join(timeout=10)
    stream, counts = sent["counts"], source.counts
    injected = stream.garbage + stream.duplicated + stream.reordered
    assert injected > 0 and stream.dropped > 0
    assert counts.received + counts.skipped == stream.datagrams
    assert counts.skipped >= injected
    assert counts.malformed == stream.garbage and counts.duplicate == stream.duplicated
    assert counts.late == stream.reordered
    last_seq = round(track.time[-1] * data.rate)  # drops after the last frame received cannot be seen
    assert counts.lost == sum(1 for s in stream.dropped_seqs if s < last_seq)
    assert len(track) == counts.received
    settled = track.time > SETTLE_S
    errors = tracking_errors(finger, track, truth.time, truth.q)[settled]
    coverage = np.mean(np.abs(errors) <= 2 * track.q_std[settled], axis=0)
    assert np.all(coverage > 0.8), coverage  # errors within the filter's own 2σ
    offline, _ = filter_recording(finger, data)  # every frame, no loss: what the filter can do
    offline_errors = tracking_errors(finger, offline, truth.time, truth.q)[offline.time > SETTLE_S]
    rmse, offline_rmse = (np.sqrt(np.mean(e**2, axis=0)) for e in (errors, offline_errors))
    assert np.all(rmse < 1.5 * offline_rmse + np.radians(0.5)), np.degrees([rmse, offline_rmse])


@pytest.mark.parametrize("url", ["127.0.0.1:9870", "udp://127.0.0.1", "udp://:9870", "udp://127.0.0.1:99999", "tcp://127.0.0.1:1"])
def test_bad_urls_are_one_line_errors(url: str) -> None:
    with pytest.raises(MarkerDataError, match=r"^url: .* is not a UDP address; write udp://HOST:PORT"):
        parse_udp_url(url)


@pytest.mark.timeout(30)
def test_a_taken_port_is_one_line_naming_the_url_and_for_track_its_flag(tmp_path, capsys) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        url = f"udp://127.0.0.1:{taken.getsockname()[1]}"
        with pytest.raises(MarkerDataError, match=rf"^url {url}: cannot listen \(.+\); pick another port$"):
            UdpSource(url, LABELS)
        assert main(["track", "--config", str(INDEX_FINGER), "--source", url, "--out", str(tmp_path / "a.csv")]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith(f"error: --source {url}: cannot listen (")
    assert list(tmp_path.iterdir()) == []


def _read_until(stream, prefix: str, deadline: float) -> str:
    lines = []
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line starting with {prefix!r} in {lines}")


@pytest.mark.timeout(90)
def test_sigterm_ends_live_tracking_with_a_complete_file(tmp_path, finger: MarkerModel) -> None:
    """The CLI tracks from UDP and publishes; SIGTERM stops it cleanly: counts printed, file complete."""
    out = tmp_path / "live.csv"
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(10)
    publish = f"udp://127.0.0.1:{receiver.getsockname()[1]}"
    command = [sys.executable, "-m", "artic_est.cli", "track", "--config", str(INDEX_FINGER), "--source", "udp://127.0.0.1:0",
               "--publish", publish, "--out", str(out), "--idle-timeout", "60"]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=dict(os.environ))
    try:
        listening = _read_until(process.stdout, "listening on ", time.monotonic() + 60)
        url = listening.split()[2]
        data, _ = simulate(finger, seconds=0.5, rate=480, seed=4)
        stream = stream_markers(url, data, loss=0.02, garbage=0.02, seed=2)
        first = decode_estimate(receiver.recv(65536))  # the tracker answers while running
        assert first.seq == 0 and first.markers_used > 0
        time.sleep(0.3)
        process.send_signal(signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
        receiver.close()
    assert process.returncode == 0, stderr
    summary = next(line for line in stdout.splitlines() if line.startswith("udp: "))
    received = int(summary.split("received ")[1].split(",")[0])
    malformed = int(summary.split("malformed ")[1].split(",")[0])
    assert received == stream.sent and malformed == stream.garbage
    lines = out.read_text().splitlines()
    assert lines[0].startswith("time,mcp_abd,mcp_abd_std")
    assert len(lines) == 1 + received
    assert all(len(line.split(",")) == len(lines[0].split(",")) for line in lines)
    assert not list(tmp_path.glob(".*.tmp*"))


@pytest.mark.timeout(60)
def test_a_sender_restart_is_a_new_segment_and_the_filter_reacquires(finger: MarkerModel, capsys) -> None:
    """The sender restarts (numbering and clock from 0): every frame used, times follow on, the track restarts by IK."""
    data, truth = simulate(finger, seconds=1.5, rate=240, noise=0.002, seed=7)  # the clock goes back 1.5 s: a restart
    source = UdpSource("udp://127.0.0.1:0", finger.marker_names, timeout=1.0, seconds=30)
    sender = threading.Thread(target=lambda: [stream_markers(source.url, data, realtime=False) for _ in range(2)])
    with source:
        sender.start()
        track, _ = filter_source(finger, source)
        sender.join(timeout=10)
    counts = source.counts
    assert (counts.received, counts.restarts, counts.late, counts.lost) == (2 * len(data), 1, 0, 0)
    assert np.all(np.diff(track.time) > 0)
    assert "the sender restarted (its clock went back" in capsys.readouterr().err
    n, shift = len(data), track.time[len(data)] - data.times[0]
    first = tracking_errors(finger, track, truth.time, truth.q)[:n][track.time[:n] > SETTLE_S]
    second = tracking_errors(finger, track, truth.time + shift, truth.q)[n:][track.time[n:] - shift > SETTLE_S]
    rmse_first, rmse_second = (np.sqrt(np.mean(e**2, axis=0)) for e in (first, second))
    assert np.all(rmse_second < 1.5 * rmse_first + np.radians(0.5)), np.degrees([rmse_first, rmse_second])


@pytest.mark.timeout(20)
def test_junk_datagrams_do_not_keep_an_idle_stream_open() -> None:
    source = UdpSource("udp://127.0.0.1:0", LABELS, timeout=0.3)
    stop = threading.Event()

    def junk() -> None:
        while not stop.is_set():
            _send_all(source.url, [b"not a frame"])
            time.sleep(0.01)

    sender = threading.Thread(target=junk)
    with source:
        _send_all(source.url, [encode_frame(0, 0.0, np.zeros((3, 3)))])
        sender.start()
        try:
            assert [t for t, _ in source] == [0.0]  # ends at the idle timeout although datagrams keep coming
        finally:
            stop.set()
            sender.join()
    assert source.counts.malformed > 0


@pytest.mark.timeout(60)
def test_unlabelled_points_over_udp_are_labelled_by_the_filter(finger: MarkerModel) -> None:
    from artic_est.tracking.labelling import LabellingFilter, labelled_frames

    data, truth = simulate(finger, seconds=1.0, rate=480, noise=0.003, occlusion=0.2, seed=8)
    rng = np.random.default_rng(8)
    datagrams = []
    for k, (t, frame) in enumerate(data):
        points = frame[~np.isnan(frame[:, 0])]
        datagrams.append(encode_frame(k, t, points[rng.permutation(len(points))]))
    source = UdpSource("udp://127.0.0.1:0", finger.marker_names, timeout=0.5, unlabelled=True)
    assert not source.labelled
    with source:
        _send_all(source.url, datagrams)
        ekf = JerkEKF(finger)
        labeller = LabellingFilter(ekf)
        track, _ = filter_source(finger, labelled_frames(labeller, source), ekf=ekf)
    assert len(track) == len(data) == source.counts.received
    offline, _ = filter_recording(finger, data)
    settled = track.time > SETTLE_S
    rmse = np.sqrt(np.mean(tracking_errors(finger, track, truth.time, truth.q)[settled] ** 2, axis=0))
    labelled_rmse = np.sqrt(np.mean(tracking_errors(finger, offline, truth.time, truth.q)[offline.time > SETTLE_S] ** 2, axis=0))
    assert np.all(rmse <= 1.1 * labelled_rmse), np.degrees([rmse, labelled_rmse])


@pytest.mark.timeout(20)
def test_a_slow_first_step_is_not_idleness() -> None:
    """The consumer's first step may take long (kernels compiling on a fresh install): the frames waiting meanwhile
    are still taken, the idle timeout counts only the time spent waiting for one (CI caught this)."""
    source = UdpSource("udp://127.0.0.1:0", LABELS, timeout=0.3)
    with source:
        _send_all(source.url, [encode_frame(k, 0.01 * k, np.zeros((3, 3))) for k in range(5)])
        times = []
        for t, _ in source:
            times.append(t)
            if len(times) == 1:
                time.sleep(0.6)  # longer than the idle timeout
    assert times == [0.0, 0.01, 0.02, 0.03, 0.04]
