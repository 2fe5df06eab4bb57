"""MeshcatServer and probe_server (viz/server.py): a running server joined and left running, a dead address refused."""

from __future__ import annotations

import socket

import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import ArticError
from artic_est.viz import MeshcatServer, Scene, probe_server

from conftest import INDEX_FINGER
from meshcat_client import latest, scene_messages


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.mark.meshcat
@pytest.mark.timeout(60)
def test_joining_a_running_server_leaves_it_running(finger: MarkerModel) -> None:
    with MeshcatServer() as server:
        assert probe_server(server.zmq_url) == server.web_url
        with Scene(finger, zmq_url=server.zmq_url) as scene:
            assert scene.url == server.web_url
        assert server.process.poll() is None  # the scene did not own it
        assert "/meshcat/artic_est/markers/m1/estimated" in latest(scene_messages(server.web_url))[1]
    assert server.process is None or server.process.poll() is not None


def test_probing_a_dead_address_is_a_one_line_error() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # nobody listens there once closed
    with pytest.raises(ArticError, match="no MeshCat server answers"):
        probe_server(f"tcp://127.0.0.1:{port}", timeout_s=0.3)
