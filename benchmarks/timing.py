"""Timing, saving and comparing for the benchmarks (mink's bench style): per-call samples in µs.

`measure(fn)` warms up, then times every call of `fn` on its own with `perf_counter` (garbage
collection off) over several runs, and keeps median / p95 / p99. `save` writes the results with
the command line and the versions; `compare` prints two saved runs side by side. `save_json` is
every benchmark's `--save`: its figures as JSON after the command line and the environment.
"""

from __future__ import annotations

import gc
import json
import platform
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Stats:
    """Per-call time statistics in [µs] over n calls (runs × calls per run)."""

    median_us: float
    p95_us: float
    p99_us: float
    mean_us: float
    best_us: float  # the lowest per-run median: the figure least disturbed by other processes
    spread_us: float  # max - min of the per-run medians: how noisy the machine was
    n: int

    @classmethod
    def of(cls, samples_s: np.ndarray, runs: int) -> Stats:
        us = 1e6 * np.asarray(samples_s, float)
        medians = [np.median(r) for r in np.array_split(us, runs)]
        return cls(
            float(np.median(us)),
            float(np.percentile(us, 95)),
            float(np.percentile(us, 99)),
            float(us.mean()),
            float(min(medians)),
            float(max(medians) - min(medians)),
            len(us),
        )


def measure(fn: Callable[[], object], calls: int = 2000, runs: int = 5, warmup: int = 200) -> Stats:
    """Time `calls` × `runs` calls of fn() one by one, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    clock = time.perf_counter
    samples = np.empty(calls * runs)
    enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(calls * runs):
            t0 = clock()
            fn()
            samples[k] = clock() - t0
    finally:
        if enabled:
            gc.enable()
    return Stats.of(samples, runs)


def command_line() -> str:
    """The command that ran this benchmark, for the report."""
    return "python " + " ".join(shlex.quote(a) for a in sys.argv)


def environment() -> dict:
    """Versions and machine, saved beside the figures."""
    import numba
    import pinocchio

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pinocchio.__version__,
        "numba": numba.__version__,
        "machine": platform.processor() or platform.machine(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def table(headers: list[str], rows: list[list]) -> str:
    """A markdown table; floats with 4 significant digits."""

    def cell(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def save_json(path: str, figures: dict) -> None:
    """Write a benchmark's figures as JSON: "command" and "environment" first, then the keys of `figures`."""
    with open(path, "w") as f:
        json.dump({"command": command_line(), "environment": environment(), **figures}, f, indent=2)
    print(f"saved {path}")


def save(path: str, results: dict[str, Stats], extra: dict | None = None) -> None:
    """Write results (name -> Stats) and `extra` with `save_json`, in the layout `compare` reads."""
    save_json(path, {"results": {k: asdict(v) for k, v in results.items()}, "extra": extra or {}})


def compare(path_a: str, path_b: str) -> str:
    """Markdown table of the median and p99 of every result in both files, with b / a ratios."""
    with open(path_a) as f:
        a = json.load(f)["results"]
    with open(path_b) as f:
        b = json.load(f)["results"]
    rows = []
    for name in a:
        if name in b:
            ma, mb = a[name]["median_us"], b[name]["median_us"]
            pa, pb = a[name]["p99_us"], b[name]["p99_us"]
            rows.append([name, ma, mb, mb / ma, pa, pb, pb / pa])
    headers = ["case", "median a µs", "median b µs", "b/a", "p99 a µs", "p99 b µs", "b/a"]
    return f"a = {path_a}, b = {path_b}\n\n" + table(headers, rows)


PREDICT_S = 1e-3  # the 1 kHz prediction step


class Replay:
    """Replays a simulated recording through a filter as the paper's cycle, frame after frame.

    A frame cycle is `filt.predict(t0 + 1 ms)`, `filt.predict(t0 + 2 ms)`, `filt.step(t1, frame)`.
    Time keeps running when the recording wraps around (the frames repeat, shifted in time).
    """

    def __init__(self, filt, times: np.ndarray, markers: np.ndarray) -> None:
        self.filt, self.markers = filt, markers
        self.period = times[1] - times[0]
        self.k = 0
        self.t = 0.0
        filt.step(0.0, markers[0])

    def cycle(self) -> None:
        t0 = self.t
        self.k += 1
        self.t = self.k * self.period
        self.filt.predict(t0 + PREDICT_S)
        self.filt.predict(t0 + 2 * PREDICT_S)
        self.filt.step(self.t, self.markers[self.k % len(self.markers)])
