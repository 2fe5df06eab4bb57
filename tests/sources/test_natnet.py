"""NatNetSource (sources/natnet.py) from the simulated Motive: maps, counts, tracks, and ends cleanly."""

from __future__ import annotations

import socket
import sys
import threading
import time

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.sources.base import MarkerData
from artic_est.sources.natnet import NatNetSource
from artic_est.sources.natnet_server import NatNetServer
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import filter_recording, filter_source, tracking_errors

from conftest import INDEX_FINGER, assert_close

try:
    import natnet
except ImportError:  # the live extra is not installed: only the tests without a natnet client run
    natnet = None
needs_natnet = pytest.mark.skipif(natnet is None, reason="needs the natnet package (pip install 'artic-est[live]')")

SETTLE_S = 0.2  # the filter's convergence from its first-frame IK
TIMEOUT_S = 0.5  # the sources' idle timeout: the end of a served recording


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def _f32(markers: np.ndarray) -> np.ndarray:
    return np.asarray(markers, dtype=np.float32).astype(float)


def _receive(server: NatNetServer, labels, **options) -> tuple[NatNetSource, np.ndarray, np.ndarray]:
    """Every (t, markers) a NatNetSource yields from `server` until the recording ends."""
    with NatNetSource(server.url, labels, timeout=TIMEOUT_S, seconds=30, **options) as source:
        frames = list(source)
    assert frames, source.counts.summary()
    return source, np.array([t for t, _ in frames]), np.array([m for _, m in frames])


@needs_natnet
@pytest.mark.timeout(30)
def test_source_gets_every_frame_in_model_order(finger: MarkerModel, capsys) -> None:
    """Labels in another order, one unknown marker, one model marker absent: model order, NaN, one warning, one notice."""
    data, _ = simulate(finger, seconds=0.5, rate=480, seed=2)
    names = list(finger.marker_names)
    absent = names[2]
    served = [j for j in range(len(names)) if j != 2][::-1]
    stray = np.random.default_rng(0).normal(size=(len(data), 1, 3))
    markers = np.concatenate([data.markers[:, served], stray], axis=1)
    recording = MarkerData(data.times, markers, [names[j] for j in served] + ["zz"], data.rate)
    with NatNetServer(recording, set_name="Hand") as server:
        source, times, markers = _receive(server, names)
    err = capsys.readouterr().err
    assert f"model markers absent from the data, treated as missing: [{absent!r}]" in err
    assert "ignoring labels the model does not use: ['Hand:zz']" in err
    assert (source.counts.received, source.counts.lost, source.counts.late, source.counts.malformed) == (len(data), 0, 0, 0)
    assert source.counts.summary() == f"received {len(data)}, lost 0, late 0, malformed 0"
    assert source.labelled and source.rate == 0 and source.labels == tuple(names)
    assert source.server_info.nat_net_protocol_version == natnet.Version(4, 1, 0, 0)
    assert np.isfinite(source.last_receive_s)
    assert_close(times, data.times, atol=0)
    assert np.isnan(markers[:, 2]).all()
    keep = [j for j in range(len(names)) if j != 2]
    assert_close(markers[:, keep], _f32(data.markers[:, keep]), atol=0)


@needs_natnet
@pytest.mark.parametrize("marker_sets", [True, False], ids=["marker-set-data", "labelled-markers-only"])
@pytest.mark.timeout(30)
def test_occluded_markers_are_nan(finger: MarkerModel, marker_sets: bool) -> None:
    """From the marker set's data, or (its streaming off) from the labelled markers by asset id and member."""
    data, _ = simulate(finger, seconds=0.5, rate=480, occlusion=0.2, seed=3)
    with NatNetServer(data, marker_sets=marker_sets, prefixed=False) as server:
        source, _, markers = _receive(server, finger.marker_names)
    assert source.counts.received == len(data)
    hidden = np.isnan(data.markers)
    assert hidden.any() and np.array_equal(np.isnan(markers), hidden)
    assert_close(markers[~hidden], _f32(data.markers[~hidden]), atol=0)


@needs_natnet
@pytest.mark.timeout(30)
def test_frame_number_gaps_are_counted_lost(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=0.5, rate=480, seed=4)
    with NatNetServer(data, loss=0.1, seed=2) as server:
        source, times, _ = _receive(server, finger.marker_names)
        counts = server.counts
    assert counts.dropped > 0 and counts.sent + counts.dropped == len(data)
    assert source.counts.received == counts.sent
    last = int(np.searchsorted(data.times, times[-1]))  # drops after the last frame received cannot be seen
    assert source.counts.lost == sum(1 for k in counts.dropped_frames if k < last)
    assert np.all(np.diff(times) > 0)


@needs_natnet
@pytest.mark.timeout(60)
def test_tracking_from_the_simulated_motive(finger: MarkerModel) -> None:
    """filter_source over NatNet: errors within the filter's own 2σ and close to the offline filter's."""
    data, truth = simulate(finger, seconds=1.5, rate=480, noise=0.003, occlusion=0.05, seed=3)
    with NatNetServer(data) as server, NatNetSource(server.url, finger.marker_names, timeout=TIMEOUT_S, seconds=30) as source:
        track, _ = filter_source(finger, source)
    assert len(track) == source.counts.received == len(data)
    settled = track.time > SETTLE_S
    errors = tracking_errors(finger, track, truth.time, truth.q)[settled]
    coverage = np.mean(np.abs(errors) <= 2 * track.q_std[settled], axis=0)
    assert np.all(coverage > 0.8), coverage
    offline, _ = filter_recording(finger, data)
    offline_errors = tracking_errors(finger, offline, truth.time, truth.q)[offline.time > SETTLE_S]
    rmse, offline_rmse = (np.sqrt(np.mean(e**2, axis=0)) for e in (errors, offline_errors))
    assert np.all(rmse < 1.2 * offline_rmse + np.radians(0.1)), np.degrees([rmse, offline_rmse])


def _sorted_rows(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


@needs_natnet
@pytest.mark.parametrize("labelled", [True, False], ids=["asset-and-strays", "no-asset"])
@pytest.mark.timeout(30)
def test_unlabelled_yields_every_point_seen(finger: MarkerModel, labelled: bool) -> None:
    data, _ = simulate(finger, seconds=0.25, rate=480, occlusion=0.2, seed=5)
    strays = np.random.default_rng(1).uniform(-0.2, 0.2, size=(len(data), 2, 3))
    strays[::3, 1] = np.nan  # a reflection seen every other frame or so
    with NatNetServer(data, labelled=labelled, unlabelled=strays, seed=1) as server:
        with NatNetSource(server.url, finger.marker_names, timeout=TIMEOUT_S, unlabelled=True) as source:
            frames = list(source)
    assert not source.labelled and source.marker_map is None
    assert len(frames) == len(data)
    for k, (t, points) in enumerate(frames):
        expected = np.concatenate([data.markers[k], strays[k]])
        expected = expected[~np.isnan(expected).any(axis=1)]
        assert t == data.times[k]
        assert_close(_sorted_rows(points), _sorted_rows(_f32(expected)), atol=0)


@needs_natnet
@pytest.mark.timeout(30)
def test_no_server_is_a_one_line_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # bound, never answers
        silent.bind(("127.0.0.1", 0))
        url = f"natnet://127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(MarkerDataError) as error:
            NatNetSource(url, ["a"])
    message = str(error.value)
    assert message == f"url {url}: no NatNet server answered in 2 s; check Motive's streaming is on, in unicast"


@needs_natnet
@pytest.mark.timeout(30)
def test_a_server_without_the_models_markers_is_refused_and_leaves_no_thread(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=0.25, rate=480, seed=6)
    before = threading.active_count()
    with NatNetServer(data) as server:
        with pytest.raises(MarkerDataError, match="no marker label in common with the model"):
            NatNetSource(server.url, ["x", "y"])
        deadline = time.monotonic() + 5
        while server.clients and time.monotonic() < deadline:  # NAT_DISCONNECT on the way out
            time.sleep(0.01)
        assert server.clients == []
    assert threading.active_count() == before


@needs_natnet
@pytest.mark.timeout(30)
def test_stop_and_close_end_the_stream_cleanly(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=5.0, rate=240, seed=7)
    before = threading.active_count()
    stop = threading.Event()
    with NatNetServer(data) as server:
        source = NatNetSource(server.url, finger.marker_names, stop=stop)
        with source:
            taken = 0
            for _ in source:
                taken += 1
                if taken == 20:
                    stop.set()
            assert taken == 20
        stop.clear()
        assert list(source) == []  # closed: ends at once
        source.close()  # idempotent
    assert threading.active_count() == before


def test_a_missing_natnet_package_is_a_one_line_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "natnet", None)  # import natnet -> ImportError
    with pytest.raises(MarkerDataError) as error:
        NatNetSource("natnet://127.0.0.1", ["a"])
    assert str(error.value) == "url natnet://127.0.0.1: needs the natnet package; pip install 'artic-est[live]'"
