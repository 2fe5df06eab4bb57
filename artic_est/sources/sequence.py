"""The order of a live stream's frames: sequence numbers unwrapped, losses counted, sender restarts found.

A sender numbers its frames (uint32 on the wire, wrapping to 0 after 2³² − 1) and stamps them with
its clock. `FrameOrder.accept(seq, t)` says whether a frame is next, late or a duplicate, and
keeps the time it hands to the filter non-decreasing:

- sequence numbers compare in serial-number arithmetic (RFC 1982): 2³² − 1 is just before 0, so
  a wrap is no gap, and a stray 2³² − 1 after 0..31 is one late frame, not 4 × 10⁹ lost;
- a restarted sender (its clock jumps back by more than `restart_s`, its numbering jumps back
  while its clock goes on, or its numbering jumps ahead by more than `max_gap`) starts a new
  segment: counted, described in `event`, never counted as lost or late; when the clock jumped
  back, the segment's times are shifted to continue `gap_s` after the last frame, so the filter
  sees a gap and re-acquires the track by IK.
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

SEQUENCE_MODULUS = 1 << 32
SEEN_WINDOW = 4096
"""Sequence numbers remembered for duplicate detection; an older repeat counts as late."""
RESTART_S = 1.0
"""A sender clock jumping back by more than this [s] is a restart (reordering is ms, not s)."""
MAX_GAP = 1 << 16
"""A numbering jump ahead by more than this (136 s at 480 Hz) is a restart, not lost frames."""
GAP_S = 1.0
"""The time [s] a restarted segment is put after the last frame (longer than the filter's re-acquire gap)."""


class OrderCounts(Protocol):
    """The counters `FrameOrder` keeps (a source's counts dataclass)."""

    received: int
    lost: int
    late: int
    duplicate: int
    restarts: int


class FrameOrder:
    """Classifies each arriving frame by its sequence number and time (see the module doc).

    Args:
        counts: The source's counters, updated in place (received, lost, late, duplicate, restarts).

    Attributes:
        event: A one-line description of the last restart, or None; the caller reports and clears it.
    """

    def __init__(self, counts: OrderCounts, restart_s: float = RESTART_S, max_gap: int = MAX_GAP, gap_s: float = GAP_S) -> None:
        self.counts = counts
        self.restart_s, self.max_gap, self.gap_s = restart_s, max_gap, gap_s
        self.event: str | None = None
        self._seen: set[int] = set()
        self._order: deque[int] = deque()
        self._newest_seq = -1  # on the wire
        self._newest = 0  # unwrapped
        self._first = 0
        self._newest_t = 0.0
        self._unique = 0
        self._lost_before = 0  # in earlier segments
        self._shift = 0.0  # added to this segment's times

    def accept(self, seq: int, t: float) -> float | None:
        """The filter time [s] of frame (seq, t [s]) if it is to be used, None if late or a duplicate."""
        counts = self.counts
        if self._newest_seq < 0:
            self._start(seq, t, 0.0)
            return t
        step = (seq - self._newest_seq) % SEQUENCE_MODULUS
        if step >= SEQUENCE_MODULUS // 2:
            step -= SEQUENCE_MODULUS
        if t < self._newest_t - self.restart_s:
            return self._restart(seq, t, f"its clock went back from {self._newest_t:.3f} s to {t:.3f} s", shift=True)
        if step > self.max_gap:
            return self._restart(seq, t, f"its numbering jumped from {self._newest_seq} to {seq}", shift=False)
        if step < 0 and t > self._newest_t:
            return self._restart(seq, t, f"its numbering went back from {self._newest_seq} to {seq}", shift=False)
        unwrapped = self._newest + step
        if unwrapped in self._seen:
            counts.duplicate += 1
            return None
        if step <= 0 or t < self._newest_t:
            counts.late += 1
            if unwrapped > self._first:  # it arrived, too late to use: not lost
                self._remember(unwrapped)
                if step > 0:
                    self._newest, self._newest_seq = unwrapped, seq
                self._count_lost()
            return None
        self._newest, self._newest_seq, self._newest_t = unwrapped, seq, t
        self._remember(unwrapped)
        self._count_lost()
        counts.received += 1
        return t + self._shift

    def _start(self, seq: int, t: float, shift: float) -> None:
        self._seen.clear()
        self._order.clear()
        self._newest_seq, self._newest, self._first, self._newest_t, self._unique, self._shift = seq, 0, 0, t, 0, shift
        self._remember(0)
        self.counts.received += 1

    def _restart(self, seq: int, t: float, why: str, shift: bool) -> float:
        last = self._newest_t + self._shift
        self._lost_before = self.counts.lost
        self.counts.restarts += 1
        keep = self._shift if t + self._shift >= last else last - t  # never back in time
        self._start(seq, t, last + self.gap_s - t if shift else keep)
        self.event = f"the sender restarted ({why}): segment {self.counts.restarts + 1}" + (
            f", its times shifted by {self._shift:+.3f} s to follow on" if shift else ""
        )
        return t + self._shift

    def _remember(self, unwrapped: int) -> None:
        self._unique += 1
        self._seen.add(unwrapped)
        self._order.append(unwrapped)
        if len(self._order) > SEEN_WINDOW:
            self._seen.discard(self._order.popleft())

    def _count_lost(self) -> None:
        self.counts.lost = self._lost_before + self._newest - self._first + 1 - self._unique
