"""The simulated Motive (sources/natnet_server.py): what `natnet`'s own client reads of it, its command port answering
like Motive's, serve_natnet serving to the end."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.errors import MarkerDataError
from artic_est.sources.natnet import NatNetSource
from artic_est.sources.natnet_protocol import NAT_CONNECT, NAT_REQUEST, NAT_RESPONSE, NAT_SERVERINFO, NAT_UNRECOGNIZED_REQUEST
from artic_est.sources.natnet_server import NatNetServer, serve_natnet
from artic_est.sources.sim import simulate

from conftest import INDEX_FINGER, assert_close

TIMEOUT_S = 0.5  # the source's idle timeout: the end of a served recording


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def _f32(markers: np.ndarray) -> np.ndarray:
    return np.asarray(markers, dtype=np.float32).astype(float)


@pytest.mark.parametrize("version", [(4, 1), (3, 1)], ids=["natnet4.1", "natnet3.1"])
@pytest.mark.timeout(30)
def test_natnets_own_client_reads_the_simulated_motive(finger: MarkerModel, version: tuple[int, int]) -> None:
    """The plain natnet API, unicast: server info, model definitions and every frame with the recording's values."""
    natnet = pytest.importorskip("natnet")
    data, _ = simulate(finger, seconds=0.25, rate=480, occlusion=0.1, seed=1)
    frames, descriptions = [], []
    with NatNetServer(data, natnet_version=version, set_name="Finger") as server:
        client = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1", command_port=server.command_port,
                                     data_port=server.data_port, use_multicast=False)  # fmt: skip
        client.on_data_frame_received_event.handlers.append(frames.append)
        client.on_data_description_received_event.handlers.append(descriptions.append)
        with client:
            info = client.server_info
            client.request_modeldef()
            client.run_async()
            assert server.wait(10)
            deadline = time.monotonic() + 5
            while (len(frames) < len(data) or not descriptions) and time.monotonic() < deadline:
                time.sleep(0.02)
    assert info.application_name == "artic-est simulated Motive"
    assert info.nat_net_protocol_version == natnet.Version(*version, 0, 0)
    (marker_set,) = descriptions[0].marker_sets
    assert marker_set.name == "Finger" and marker_set.marker_names == tuple(f"Finger:{label}" for label in data.labels)
    assert [f.prefix.frame_number for f in frames] == list(range(len(data)))
    for k, frame in enumerate(frames):
        assert frame.suffix.timestamp == data.times[k]
        visible = ~np.isnan(data.markers[k]).any(axis=1)
        (streamed,) = frame.marker_sets
        assert streamed.model_name == "Finger"
        assert_close(np.array(streamed.marker_pos_list)[visible], _f32(data.markers[k][visible]), atol=0)
        labelled = frame.labeled_markers
        assert [(m.model_id, m.marker_id) for m in labelled] == [(1, j + 1) for j in range(len(data.labels))]
        assert [m.occluded for m in labelled] == list(~visible)
        assert all(m.has_model and m.residual >= 0 for m in labelled)
        assert_close(np.array([m.pos for m in labelled])[visible], _f32(data.markers[k][visible]), atol=0)


@pytest.mark.timeout(30)
def test_serve_natnet_serves_one_pass_and_stops_on_request(finger: MarkerModel) -> None:
    pytest.importorskip("natnet")  # the client, NatNetSource
    data, _ = simulate(finger, seconds=0.25, rate=480, seed=8)
    servers: list[NatNetServer] = []
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(counts=serve_natnet("natnet://127.0.0.1:0?data=0", data, ready=servers.append)))
    thread.start()
    deadline = time.monotonic() + 10
    while not servers and time.monotonic() < deadline:
        time.sleep(0.01)
    with NatNetSource(servers[0].url, finger.marker_names, timeout=TIMEOUT_S) as source:
        received = sum(1 for _ in source)
    thread.join(10)
    assert not thread.is_alive()
    counts = result["counts"]
    assert (counts.frames, counts.sent, counts.passes, counts.clients) == (len(data), len(data), 1, 1) and received == len(data)
    stop = threading.Event()
    stop.set()  # no client ever comes: stop ends serving
    assert serve_natnet("natnet://127.0.0.1:0?data=0", data, stop=stop).passes == 0


@pytest.mark.timeout(30)
def test_the_command_port_answers_like_motive(finger: MarkerModel) -> None:
    """Raw packets: server info (279 bytes, the data port), FrameRate, an unrecognized request."""
    data, _ = simulate(finger, seconds=0.25, rate=480, seed=9)
    with NatNetServer(data) as server, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.bind(("127.0.0.1", 0))
        client.settimeout(5)
        address = ("127.0.0.1", server.command_port)
        client.sendto(struct.pack("<HH", NAT_CONNECT, 5) + b"Ping\0", address)
        info = client.recv(65536)
        assert struct.unpack_from("<HH", info) == (NAT_SERVERINFO, 279) and len(info) == 4 + 279
        assert struct.unpack_from("<BBBBBBBBQHB", info, 4 + 256) == (3, 1, 0, 0, 4, 1, 0, 0, 10**9, server.data_port, 0)
        deadline = time.monotonic() + 5
        while not server.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.clients == [client.getsockname()]
        client.sendto(struct.pack("<HH", NAT_REQUEST, 10) + b"FrameRate\0", address)
        response = b""
        while response[:2] != NAT_RESPONSE.to_bytes(2, "little"):  # frames stream to us meanwhile
            response = client.recv(65536)
        assert struct.unpack("<HHf", response) == (NAT_RESPONSE, 4, 480.0)
        client.sendto(struct.pack("<HH", 77, 0), address)
        while response[:2] != NAT_UNRECOGNIZED_REQUEST.to_bytes(2, "little"):
            response = client.recv(65536)


def test_a_bad_loss_or_a_taken_port_names_the_argument_and_for_simulate_its_flag(finger: MarkerModel, capsys) -> None:
    data, _ = simulate(finger, seconds=0.1, rate=100)
    with pytest.raises(MarkerDataError, match=r"^loss: -0\.5 is not a probability in \[0, 1\]$"):
        NatNetServer(data, loss=-0.5)
    with NatNetServer(data) as taken:
        port = taken.command_port
        with pytest.raises(MarkerDataError, match=rf"^url natnet://127\.0\.0\.1:{port}\?data=0: cannot listen \(.+\); pick other ports"):
            NatNetServer(data, command_port=port).start()
        assert main(["simulate", "--config", str(INDEX_FINGER), "--seconds", "0.1", "--stream", f"natnet://127.0.0.1:{port}?data=0"]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith(f"error: --stream natnet://127.0.0.1:{port}?data=0: cannot listen (")
