"""Live frame order: serial-number wrap-around, late and duplicate frames, sender restarts (sources.sequence)."""

from __future__ import annotations

from dataclasses import dataclass

from artic_est.sources.sequence import GAP_S, MAX_GAP, FrameOrder


@dataclass
class Counts:
    received: int = 0
    lost: int = 0
    late: int = 0
    duplicate: int = 0
    restarts: int = 0


def run(frames: list[tuple[int, float]]) -> tuple[list[float | None], Counts, list[str]]:
    counts = Counts()
    order = FrameOrder(counts)
    out, events = [], []
    for seq, t in frames:
        out.append(order.accept(seq, t))
        if order.event:
            events.append(order.event)
            order.event = None
    return out, counts, events


def test_wrap_around_is_no_gap() -> None:
    top = 2**32 - 1
    out, counts, events = run([(top - 1, 0.0), (top, 0.01), (0, 0.02), (1, 0.03), (3, 0.05)])
    assert out == [0.0, 0.01, 0.02, 0.03, 0.05]
    assert (counts.received, counts.lost, counts.late, counts.restarts) == (5, 1, 0, 0) and not events


def test_a_stray_top_sequence_number_is_one_late_frame() -> None:
    frames = [(k, 0.01 * k) for k in range(32)] + [(2**32 - 1, 0.3)]
    out, counts, _ = run(frames)
    assert out[-1] is None
    assert (counts.received, counts.lost, counts.late, counts.restarts) == (32, 0, 1, 0)


def test_late_and_duplicate_frames_are_skipped_not_lost() -> None:
    out, counts, _ = run([(0, 0.0), (1, 0.01), (1, 0.01), (3, 0.03), (2, 0.02), (5, 0.05), (6, 0.04), (7, 0.07)])
    assert [t for t in out if t is not None] == [0.0, 0.01, 0.03, 0.05, 0.07]
    assert (counts.received, counts.duplicate, counts.late, counts.lost) == (5, 1, 2, 1)


def test_a_sender_restart_starts_a_segment_that_follows_on_in_time() -> None:
    first = [(k, 10.0 + 0.01 * k) for k in range(100)]  # 10.00 .. 10.99 s
    again = [(k, 0.01 * k) for k in range(50)]  # numbering and clock from 0
    out, counts, events = run(first + again)
    assert None not in out
    assert counts.restarts == 1 and counts.received == 150 and counts.lost == 0 and counts.late == 0
    assert len(events) == 1 and "clock went back" in events[0] and "segment 2" in events[0]
    assert out[100] - out[99] == GAP_S  # longer than the filter's re-acquire gap: it restarts by IK
    assert all(b > a for a, b in zip(out, out[1:]))


def test_numbering_reset_with_the_clock_running_on() -> None:
    out, counts, events = run([(40_000 + k, 0.01 * k) for k in range(10)] + [(k, 0.2 + 0.01 * k) for k in range(10)])
    assert None not in out and counts.restarts == 1 and counts.lost == 0
    assert out[10] == 0.2 and "numbering went back" in events[0]


def test_an_absurd_jump_ahead_is_a_restart_not_billions_lost() -> None:
    out, counts, events = run([(0, 0.0), (1, 0.01), (1 + 10 * MAX_GAP, 0.02), (2 + 10 * MAX_GAP, 0.03), (4 + 10 * MAX_GAP, 0.05)])
    assert None not in out
    assert counts.restarts == 1 and counts.lost == 1 and "jumped" in events[0]
