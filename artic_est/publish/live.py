"""Estimate publishers by URL: udp://, lsl://.

Every publisher has `send(estimate)`, `sent` and `close()`; lsl:// needs the `live` extra (pylsl),
and says so in one line when it is missing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from ..sources.live import scheme

if TYPE_CHECKING:
    from ..body.model import MarkerModel
    from ..tracking.ekf import Estimate

PUBLISHERS = ("udp://HOST:PORT", "lsl://name=NAME")


class Publisher(Protocol):
    """What `open_publisher` returns (UdpPublisher, LslPublisher)."""

    sent: int

    def send(self, estimate: Estimate) -> None: ...

    def close(self) -> None: ...


def open_publisher(url: str, model: MarkerModel, rate: float = 0.0, time_offset: float = 0.0) -> Publisher:
    """The estimate publisher at url (one of `PUBLISHERS`); `rate` and `time_offset` [s] are LSL's (see LslPublisher)."""
    if scheme(url, "url", PUBLISHERS) == "udp":
        from .udp import UdpPublisher

        return UdpPublisher(url, model.nq, model.nv)
    from .lsl import LslPublisher

    return LslPublisher(url, model, rate=rate, time_offset=time_offset)
