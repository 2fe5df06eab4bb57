"""Estimates published over UDP, one binary datagram per estimate (`--publish udp://HOST:PORT`).

Estimate datagram (`UdpPublisher`), binary little-endian::

    0       4 bytes         magic b"AEE1"
    4       uint32          sequence number of the estimate (0, 1, 2 ...)
    8       float64         time of the estimate [s] (the marker frame's timestamp)
    16      uint32          nq
    20      uint32          nv
    24      nq float64      q (Pinocchio's layout: see artic_est.body.model)
    ..      nv float64      q_std per tangent coordinate [rad] or [m]
    ..      float64         nis (normalised innovation squared; 0 without an update)
    ..      uint32          markers_used
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..sources.udp import MalformedDatagram, parse_udp_url

Array = npt.NDArray[np.float64]

ESTIMATE_MAGIC = b"AEE1"
ESTIMATE_HEADER = struct.Struct("<4sIdII")  # magic, seq, t [s], nq, nv: 24 bytes
ESTIMATE_TAIL = struct.Struct("<dI")  # nis, markers_used


@dataclass(frozen=True)
class EstimateDatagram:
    """A decoded estimate datagram.

    Attributes:
        seq: Sequence number.
        time: Time of the estimate [s].
        q: Configuration (nq,).
        q_std: Std per tangent coordinate (nv,).
        nis: Normalised innovation squared.
        markers_used: Markers that updated the state.
    """

    seq: int
    time: float
    q: Array
    q_std: Array
    nis: float
    markers_used: int


def decode_estimate(datagram: bytes) -> EstimateDatagram:
    """Read an estimate datagram (layout in the module doc); MalformedDatagram if it is not one."""
    if len(datagram) < ESTIMATE_HEADER.size or datagram[:4] != ESTIMATE_MAGIC:
        raise MalformedDatagram("not an estimate datagram")
    _, seq, t, nq, nv = ESTIMATE_HEADER.unpack_from(datagram)
    if len(datagram) != ESTIMATE_HEADER.size + 8 * (nq + nv) + ESTIMATE_TAIL.size:
        raise MalformedDatagram("estimate datagram of the wrong size")
    values = np.frombuffer(datagram, dtype="<f8", count=nq + nv, offset=ESTIMATE_HEADER.size)
    nis, used = ESTIMATE_TAIL.unpack_from(datagram, ESTIMATE_HEADER.size + 8 * (nq + nv))
    return EstimateDatagram(seq, t, values[:nq].copy(), values[nq:].copy(), nis, used)


class UdpPublisher:
    """Sends each estimate as one binary datagram (layout in the module doc) to 'udp://HOST:PORT'.

    `send` packs into a preallocated buffer and never blocks (a full socket buffer drops the
    datagram and counts it in `dropped`).
    """

    def __init__(self, url: str, nq: int, nv: int) -> None:
        self.url = url
        self._address = parse_udp_url(url)
        self._socket = socket.socket(socket.AF_INET6 if ":" in self._address[0] else socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.setblocking(False)
        self.nq, self.nv = nq, nv
        self._buffer = bytearray(ESTIMATE_HEADER.size + 8 * (nq + nv) + ESTIMATE_TAIL.size)
        self._values = np.frombuffer(self._buffer, dtype="<f8", count=nq + nv, offset=ESTIMATE_HEADER.size)
        self._tail = ESTIMATE_HEADER.size + 8 * (nq + nv)
        self.sent = 0
        self.dropped = 0

    def send(self, estimate) -> None:
        """Send an `ekf.Estimate` (time, q, q_std, nis, used)."""
        ESTIMATE_HEADER.pack_into(self._buffer, 0, ESTIMATE_MAGIC, self.sent & 0xFFFFFFFF, estimate.time, self.nq, self.nv)
        self._values[: self.nq] = estimate.q
        self._values[self.nq :] = estimate.q_std
        ESTIMATE_TAIL.pack_into(self._buffer, self._tail, estimate.nis, int(np.count_nonzero(estimate.used)))
        try:
            self._socket.sendto(self._buffer, self._address)
        except (BlockingIOError, InterruptedError):
            self.dropped += 1
        self.sent += 1

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()

    def __enter__(self) -> UdpPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
