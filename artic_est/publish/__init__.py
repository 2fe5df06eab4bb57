"""Estimates published live: UDP datagrams, LSL outlets, opened by URL (`--publish`).

A layer above `artic_est.sources`: a publisher may use a source's protocol pieces (URL parsing, the
datagram error), never the reverse. The public names load on first use (PEP 562).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .live import Publisher, open_publisher
    from .lsl import LslPublisher, estimate_channel_names
    from .udp import EstimateDatagram, UdpPublisher, decode_estimate

_LAZY = {  # public name -> the submodule that defines it
    "Publisher": "live",
    "open_publisher": "live",
    "LslPublisher": "lsl",
    "estimate_channel_names": "lsl",
    "EstimateDatagram": "udp",
    "UdpPublisher": "udp",
    "decode_estimate": "udp",
}

__all__ = [
    "EstimateDatagram",
    "LslPublisher",
    "Publisher",
    "UdpPublisher",
    "decode_estimate",
    "estimate_channel_names",
    "open_publisher",
]

__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
