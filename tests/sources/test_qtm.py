"""QtmSource (sources/qtm.py) over loopback from the simulated QTM: every frame in model order, gaps, garbled frames,
tracking, unlabelled points, and each failure in one line."""

from __future__ import annotations

import socket
import sys
import threading

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.sources import qtm
from artic_est.sources.base import MarkerData
from artic_est.sources.qtm import QtmSource
from artic_est.sources.qtm_server import QtmServer
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import filter_recording, filter_source, tracking_errors

from conftest import INDEX_FINGER, assert_close
from recordings import assert_equal_with_nan

qtm_rt = pytest.importorskip("qtm_rt")  # the live extra

SETTLE_S = 0.2  # the filter's convergence from its first-frame IK


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module")
def recording(finger: MarkerModel):
    return simulate(finger, seconds=0.5, rate=480, noise=0.002, occlusion=0.1, seed=5)


def as_sent(markers: np.ndarray) -> np.ndarray:
    """What QTM carries: float32 [mm], read back as float64 [m]."""
    return (markers * 1000.0).astype(np.float32).astype(np.float64) * 1e-3


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# QtmSource ------------------------------------------------------------------------------------


def test_source_gets_every_frame_in_model_order(finger: MarkerModel, recording, capsys) -> None:
    """The server's labels shuffled, one model marker absent and one unknown label: matched by name."""
    data, _ = recording
    order = np.random.default_rng(0).permutation(len(data.labels))[1:]  # drops one model marker
    absent = data.labels[np.setdiff1d(np.arange(len(data.labels)), order)[0]]
    extra = np.full((len(data), 1, 3), 0.25)
    served = MarkerData(data.times, np.concatenate([data.markers[:, order], extra], axis=1),
                        (*[data.labels[i] for i in order], "bogus"), data.rate)  # fmt: skip
    with QtmServer(served, realtime=False) as server, QtmSource(server.url, finger.marker_names, timeout=5) as source:
        frames = list(source)
    err = capsys.readouterr().err
    assert f"warning: url {server.url}: model markers absent from the data, treated as missing: ['{absent}']" in err
    assert f"notice: url {server.url}: ignoring labels the model does not use: ['bogus']" in err
    assert source.qtm_labels == served.labels and source.rate == 480 and source.labelled
    assert source.counts.summary() == f"received {len(data)}, lost 0, late 0, malformed 0"
    assert "RTfromFileStopped" in source.end_reason
    times = np.array([t for t, _ in frames])
    assert_close(times, np.round(data.times * 1e6) * 1e-6, atol=0)
    markers = np.array([m for _, m in frames])
    expected = as_sent(data.markers)
    expected[:, finger.marker_names.index(absent)] = np.nan
    assert np.isnan(expected).any(axis=2).sum() > len(data)  # occlusions beyond the absent marker
    assert_equal_with_nan(markers, expected)


def test_frame_number_gaps_are_counted_as_lost(finger: MarkerModel, recording) -> None:
    data, _ = recording
    with QtmServer(data, realtime=False, loss=0.1, seed=2) as server, QtmSource(server.url, finger.marker_names, timeout=5) as source:
        times = [t for t, _ in source]
    (stream,) = server.streams
    dropped = np.array(stream.dropped)
    assert 0 < len(dropped) and stream.ended
    kept = np.setdiff1d(np.arange(len(data)), dropped)
    assert source.counts.received == len(times) == stream.sent == len(kept)
    assert source.counts.lost == np.count_nonzero((dropped > kept[0]) & (dropped < kept[-1]))
    assert_close(times, np.round(data.times[kept] * 1e6) * 1e-6, atol=0)


class GarbledServer(QtmServer):
    """Every 10th frame's 3D component claims one marker more than QTM has labels."""

    def data_packet(self, k: int, components: list[int], rng=None) -> bytes:
        packet = super().data_packet(k, components, rng)
        if k % 10 != 3:
            return packet
        count_at = 8 + 16 + 8  # packet header, data header, component header
        count = int.from_bytes(packet[count_at : count_at + 4], "little")
        return packet[:count_at] + (count + 1).to_bytes(4, "little") + packet[count_at + 4 :]


def test_malformed_frames_are_counted_and_skipped(finger: MarkerModel, recording) -> None:
    data, _ = recording
    with GarbledServer(data, realtime=False) as server, QtmSource(server.url, finger.marker_names, timeout=5) as source:
        numbers = [round(t * data.rate) for t, _ in source]
    garbled = [k for k in range(len(data)) if k % 10 == 3]
    assert source.counts.malformed == len(garbled)
    assert source.counts.received == len(data) - len(garbled) == len(numbers)
    assert source.counts.lost == len(garbled)  # their frame numbers never came in a usable frame
    assert not set(garbled) & set(numbers)


def test_tracking_over_qtm_matches_the_truth(finger: MarkerModel) -> None:
    """Real-time pacing, the filter in the consumer loop: estimates as good as filtering the recording."""
    data, truth = simulate(finger, seconds=1.0, rate=480, noise=0.002, occlusion=0.05, seed=3)
    with QtmServer(data) as server, QtmSource(server.url, finger.marker_names, timeout=5) as source:
        track, _ = filter_source(finger, source)
    assert len(track) == source.counts.received == len(data)
    settled = track.time > SETTLE_S
    errors = tracking_errors(finger, track, truth.time, truth.q)[settled]
    offline, _ = filter_recording(finger, data)
    offline_errors = tracking_errors(finger, offline, truth.time, truth.q)[offline.time > SETTLE_S]
    rmse, offline_rmse = (np.sqrt(np.mean(e**2, axis=0)) for e in (errors, offline_errors))
    assert np.all(rmse < 1.1 * offline_rmse + np.radians(0.05)), np.degrees([rmse, offline_rmse])
    coverage = np.mean(np.abs(errors) <= 2 * track.q_std[settled], axis=0)
    assert np.all(coverage > 0.8), coverage  # errors within the filter's own 2σ


def test_unlabelled_points_come_in_any_order(finger: MarkerModel, recording) -> None:
    data, _ = recording
    expected = as_sent(data.markers)
    with QtmServer(data, realtime=False, shuffle=True, seed=4) as server:
        with QtmSource(server.url, finger.marker_names, timeout=5, unlabelled=True) as source:
            frames = [(t, points, source.last_ids) for t, points in source]
    assert not source.labelled and source.qtm_labels == () and len(frames) == len(data)
    shuffled = 0
    for k, (_, points, ids) in enumerate(frames):
        seen = np.flatnonzero(~np.isnan(expected[k, :, 0]))
        assert points.shape == (len(seen), 3)
        assert sorted(ids) == list(seen + 1)
        assert_close(points, expected[k, ids - 1], atol=0)
        shuffled += not np.all(np.diff(ids) > 0)
    assert shuffled > len(data) // 2


def test_close_mid_stream_stops_the_stream(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=20.0, rate=480, seed=6)
    with QtmServer(data) as server:
        source = QtmSource(server.url, finger.marker_names, timeout=5)
        for k, _ in enumerate(source):
            if k == 20:
                break
        assert source.end_reason == "stop" and not source._thread.is_alive()
        stop = threading.Event()
        seconds = QtmSource(server.url, finger.marker_names, timeout=5, seconds=0.1, stop=stop)
        assert 0 < sum(1 for _ in seconds) < len(data)
        assert seconds.end_reason == "0.1 s passed"
        stopped = QtmSource(server.url, finger.marker_names, timeout=5, stop=stop)
        stop.set()
        assert list(stopped) == [] and stopped.end_reason == "stop"
        for _ in range(100):
            if server.connected == 0:
                break
            threading.Event().wait(0.02)
        assert server.connected == 0
        assert len(server.streams) == 3 and not any(s.ended for s in server.streams)


# errors ---------------------------------------------------------------------------------------


def test_connection_refused_is_one_line() -> None:
    url = f"qtm://127.0.0.1:{free_port()}"
    with pytest.raises(MarkerDataError) as error:
        QtmSource(url, ["m1"], timeout=2)
    assert str(error.value) == (
        f"url {url}: no QTM answered (connection refused); check QTM is running with real-time output enabled"
    )


def test_silent_server_and_refused_version_are_one_line(monkeypatch, recording) -> None:
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        url = f"qtm://127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(MarkerDataError, match=r"QTM did not answer RT protocol version 1\.25 within 0\.3 s; check QTM is running"):
            QtmSource(url, ["m1"], timeout=0.3)
    monkeypatch.setattr(qtm, "RT_VERSION", "1.99")
    with QtmServer(recording[0]) as server, pytest.raises(MarkerDataError, match=r"refused RT protocol version 1\.99"):
        QtmSource(server.url, ["m1"], timeout=2)


def test_no_label_in_common_is_one_line(recording) -> None:
    with QtmServer(recording[0]) as server, pytest.raises(MarkerDataError, match="no marker label in common with the model") as error:
        QtmSource(server.url, ["x", "y"], timeout=2)
    assert "\n" not in str(error.value) and "'m1'" in str(error.value)


def test_missing_qtm_rt_is_one_line(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "qtm_rt", None)
    with pytest.raises(MarkerDataError) as error:
        QtmSource("qtm://127.0.0.1", ["m1"])
    assert str(error.value) == "url qtm://127.0.0.1:22223: needs the qtm-rt package; pip install 'artic-est[live]'"
