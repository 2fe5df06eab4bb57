"""Preview sweeps of a model's joints and replays of a finished Track, paced at <= 60 Hz."""

from __future__ import annotations

import threading
import time as wallclock
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import ArticError
from .scene import Scene

Array = npt.NDArray[np.float64]

DISPLAY_HZ = 60.0
"""Highest display rate [Hz]."""
UNBOUNDED_SWEEP = {"rad": 1.0, "m": 0.05}
"""Half-range a preview sweeps for a joint without limits, [rad] or [m]."""


def frame_names(model: MarkerModel) -> dict[str, list[str]]:
    """The names a preview shows: root link, joints (tracked), links, markers."""
    return {
        "root link": [model.config.base.link],
        "joints": list(model.joint_names),
        "links": list(model.config.urdf_info.links),
        "markers": list(model.marker_names),
    }


def sweep_configurations(model: MarkerModel, seconds_per_joint: float = 2.0, rate_hz: float = DISPLAY_HZ) -> Iterator[tuple[str, Array]]:
    """(joint, q) poses moving each tracked joint in turn 0 -> upper -> lower -> 0 (clipped to its limits).

    A joint without limits sweeps ±1 rad (±5 cm for a prismatic joint); the others stay at zero.
    """
    table = model.joint_table
    n = max(2, int(round(seconds_per_joint * rate_hz)))
    for row, name in enumerate(table.names):
        i, unit, lower, upper = table.q_index[row], table.units[row], table.lower[row], table.upper[row]
        lo, hi = (-UNBOUNDED_SWEEP[unit], UNBOUNDED_SWEEP[unit])
        if not table.continuous[row]:
            if np.isfinite(lower):
                lo = lower
            elif np.isfinite(upper):
                lo = upper - 2 * UNBOUNDED_SWEEP[unit]
            hi = upper if np.isfinite(upper) else lo + 2 * UNBOUNDED_SWEEP[unit]
        start = float(np.clip(0.0, lo, hi))
        waypoints = np.array([start, hi, lo, start])
        distance = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(waypoints)))])
        for s in np.union1d(np.linspace(0.0, distance[-1], n), distance):  # through the limits exactly
            value = float(np.interp(s, distance, waypoints))
            q = model.neutral()
            if table.continuous[row]:
                q[i], q[i + 1] = np.cos(value), np.sin(value)
            else:
                q[i] = value
            yield name, q


class _Pacer:
    """Sleeps so that successive `wait()` calls are at least 1/rate_hz apart."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.next = wallclock.perf_counter()

    def wait(self, stop: threading.Event | None = None) -> None:
        self.next += self.period
        delay = self.next - wallclock.perf_counter()
        if delay > 0:
            if stop is not None:
                stop.wait(delay)
            else:
                wallclock.sleep(delay)
        else:
            self.next = wallclock.perf_counter()  # behind: drop the backlog, never catch up


def preview(scene: Scene, seconds_per_joint: float = 2.0, hold_s: float = 0.0, stop: threading.Event | None = None) -> int:
    """Sweep each joint through its limits at <= 60 Hz, back to zero, then hold; returns frames drawn."""
    pacer = _Pacer(DISPLAY_HZ)
    drawn = 0
    for _, q in sweep_configurations(scene.model, seconds_per_joint):
        if stop is not None and stop.is_set():
            break
        scene.show(q)
        drawn += 1
        pacer.wait(stop)
    scene.show(scene.model.neutral())
    if hold_s > 0:
        (stop or threading.Event()).wait(hold_s)
    return drawn + 1


def replay(scene: Scene, track, data=None, speed: float = 1.0, rate_hz: float = DISPLAY_HZ, stop: threading.Event | None = None) -> int:
    """Play a finished Track at real speed (× speed) at <= rate_hz; returns the frames drawn.

    Args:
        scene: Where to draw.
        track: A `tracking.Track`; its q_std gives the (diagonal) uncertainty.
        data: The MarkerData it came from, to show the measured markers (nearest frame in time).
        speed: Playback speed factor.
        rate_hz: Display rate [Hz].
        stop: Ends the replay early when set.
    """
    if not speed > 0:
        raise ArticError(f"replay speed {speed} is not > 0; give a factor like 1 (real time)")
    start = wallclock.perf_counter()
    pacer = _Pacer(rate_hz)
    drawn = 0
    last = len(track) - 1
    while stop is None or not stop.is_set():
        t = track.time[0] + speed * (wallclock.perf_counter() - start)
        k = min(int(np.searchsorted(track.time, t, side="right")) - 1, last)
        frame = None
        if data is not None:
            f = min(int(np.searchsorted(data.times, track.time[k] - 1e-9)), len(data) - 1)
            frame = data.markers[f]
        scene.show(track.q[k], frame, track.gated[k], np.diag(track.q_std[k] ** 2))
        drawn += 1
        if k == last:
            break
        pacer.wait(stop)
    return drawn
