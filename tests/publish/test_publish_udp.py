"""The estimate datagram (publish/udp.py): the documented layout on loopback, decoding refuses what is no estimate."""

from __future__ import annotations

import socket
import struct

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.publish.udp import ESTIMATE_HEADER, UdpPublisher, decode_estimate
from artic_est.sources.udp import MalformedDatagram, encode_frame
from artic_est.tracking.ekf import JerkEKF

from conftest import CHAIN_FLOATING, INDEX_FINGER, assert_close


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def receiver() -> socket.socket:
    """A UDP socket bound on loopback, a 5 s timeout."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5)
    return sock


@pytest.mark.timeout(20)
def test_publisher_sends_the_documented_layout(finger: MarkerModel) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as receiver:
        receiver.bind(("127.0.0.1", 0))
        receiver.settimeout(5)
        port = receiver.getsockname()[1]
        ekf = JerkEKF(finger)
        q = finger.neutral()
        estimate = ekf.step(0.25, finger.positions(q))
        with UdpPublisher(f"udp://127.0.0.1:{port}", finger.nq, finger.nv) as publisher:
            publisher.send(estimate)
            publisher.send(estimate)
        first, second = decode_estimate(receiver.recv(65536)), decode_estimate(receiver.recv(65536))
    assert (first.seq, second.seq) == (0, 1)
    assert first.time == 0.25 and first.markers_used == int(estimate.used.sum()) == finger.n_markers
    assert_close(first.q, estimate.q, atol=0)
    assert_close(first.q_std, estimate.q_std, atol=0)
    assert first.nis == estimate.nis
    with pytest.raises(MalformedDatagram):
        decode_estimate(encode_frame(0, 0.0, np.zeros((3, 3))))


@pytest.mark.timeout(20)
def test_a_floating_base_estimate_round_trips_byte_for_byte() -> None:
    """nq != nv (a free flyer): the datagram carries q (nq,) then q_std (nv,), then nis and the marker count."""
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    q = model.random_configuration(np.random.default_rng(1), margin=0.2)
    estimate = JerkEKF(model).step(3.5, model.positions(q))
    with receiver() as sock, UdpPublisher(f"udp://127.0.0.1:{sock.getsockname()[1]}", model.nq, model.nv) as publisher:
        publisher.send(estimate)
        datagram = sock.recv(65536)
    assert len(datagram) == ESTIMATE_HEADER.size + 8 * (model.nq + model.nv) + 12
    assert struct.unpack_from("<4sIdII", datagram) == (b"AEE1", 0, 3.5, model.nq, model.nv)
    decoded = decode_estimate(datagram)
    assert_close(decoded.q, estimate.q, atol=0)
    assert_close(decoded.q_std, estimate.q_std, atol=0)
    assert (decoded.nis, decoded.markers_used) == (estimate.nis, int(estimate.used.sum()))
    assert publisher.sent == 1 and publisher.dropped == 0


def test_a_datagram_of_the_wrong_size_or_magic_is_malformed(finger: MarkerModel) -> None:
    header = ESTIMATE_HEADER.pack(b"AEE1", 0, 0.0, finger.nq, finger.nv)
    good = header + bytes(8 * (finger.nq + finger.nv) + 12)
    assert decode_estimate(good).q.shape == (finger.nq,)
    for bad in (good[:-1], good + b"\0", b"AEE1", b"XXXX" + good[4:]):
        with pytest.raises(MalformedDatagram):
            decode_estimate(bad)


@pytest.mark.parametrize("url", ["udp://127.0.0.1", "tcp://127.0.0.1:9870", "udp://127.0.0.1:70000"])
def test_a_bad_publish_url_names_the_argument(finger: MarkerModel, url: str) -> None:
    with pytest.raises(MarkerDataError, match=r"^url: .*udp://HOST:PORT"):
        UdpPublisher(url, finger.nq, finger.nv)
