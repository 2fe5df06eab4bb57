"""What a batch leaves for people to read: a summary row, a log and a figure per trial, and the progress bar.

`DIR/<trial>.log` (always; written atomically, last of the trial's files) holds what `artic-est
track` and `calibrate` would have printed for the trial:

    artic-est batch: trial t0
    settings: {...}                                  the flags and files that shape its outputs (JSON)
    == calibration on FILE (MODEL) -> YAML: ok (2.1 s)    its calibration's table and warnings, when calibrated
    == tracking FILE on MODEL                        the tuned jerk_psd, the tracking summary, warnings,
    ...                                              the files written, or `error: reason` (with the
    result: {...}                                    traceback of an unexpected error); the summary row (JSON)

A re-run reads `settings:` and `result:` back (`batch`, "Re-runs"): the row of a trial it skips is
its log's, and a calibration it keeps is described by the section of the log that vouched for it.

`DIR/<trial>.png` (`plots`: .png, .pdf or .svg): one page per trial, to scan a batch by eye — a
panel per joint (the estimate with ±2σ, in deg or mm; 2 or 3 columns beyond 6 or 16 joints), the
markers the filter used per frame, and the RMS residual per marker [mm] beside √3 × its configured
noise σ (what a model that fits gives). No truth: a batch does not know it.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np
import numpy.typing as npt

from ..sources.base import atomic_output

OK, UP_TO_DATE = "ok", "ok (up to date)"
SETTINGS, RESULT, SECTION = "settings: ", "result: ", "== "
KEPT = "(kept: up to date since an earlier run)"


@dataclass(frozen=True)
class TrialResult:
    """A summary row: `frames` None and the metrics NaN when the trial failed before them; `rms_m` [m] by marker name.

    `status` is OK, UP_TO_DATE (skipped by a re-run: the numbers are its log's) or why it failed;
    `log` what the trial printed (its log's body).
    """

    trial: str
    status: str
    seconds: float
    frames: int | None = None
    nis_mean: float = math.nan
    markers_used: float = math.nan
    rms_m: dict[str, float] = field(default_factory=dict)
    log: tuple[str, ...] = field(default=(), repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status in (OK, UP_TO_DATE)

    def line(self) -> str:
        """The trial's progress line."""
        if not self.ok:
            return f"{self.trial}: failed: {self.status}"
        warned = sum(line.startswith("warning:") for line in self.log)
        note = f", {warned} warning{'s' * (warned > 1)} in {self.trial}.log" if warned else ""
        return (f"{self.trial}: {self.status}, {self.frames} frames, NIS/dof {self.nis_mean:.2f}, {self.markers_used:.1f} markers used, "
                f"{self.seconds:.1f} s{note}")

    def to_json(self) -> str:
        """The row as one JSON line (NaN as null)."""

        def number(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return json.dumps({"status": self.status, "frames": self.frames, "seconds": self.seconds, "nis_mean": number(self.nis_mean),
                           "markers_used": number(self.markers_used), "rms_m": {k: number(v) for k, v in self.rms_m.items()}})

    @classmethod
    def from_json(cls, trial: str, text: str, status: str | None = None) -> TrialResult:
        """The row `to_json` wrote (KeyError, TypeError or ValueError if it is not one), its status replaced when given."""

        def number(x: Any) -> float:
            return math.nan if x is None else float(x)

        row = json.loads(text)
        frames = None if row["frames"] is None else int(row["frames"])
        return cls(trial, status or str(row["status"]), float(row["seconds"]), frames, number(row["nis_mean"]), number(row["markers_used"]),
                   {str(k): number(v) for k, v in row["rms_m"].items()})


def write_summary(path: str | os.PathLike, results: Sequence[TrialResult], markers: Sequence[str]) -> None:
    """summary.csv: trial, status, frames, seconds, nis_mean, markers_used, rms_<marker> [m] (blank where unknown). Atomic."""

    def number(x: float | None) -> str:
        return "" if x is None or not math.isfinite(x) else f"{x:.6g}"

    with atomic_output(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["trial", "status", "frames", "seconds", "nis_mean", "markers_used"] + [f"rms_{m}" for m in markers])
        for r in results:
            frames = "" if r.frames is None else r.frames
            writer.writerow([r.trial, r.status, frames, f"{r.seconds:.3f}", number(r.nis_mean), number(r.markers_used)]
                            + [number(r.rms_m.get(m)) for m in markers])


# the log ----------------------------------------------------------------------------------------


def write_log(path: str, settings: Mapping[str, Any], calibration: Sequence[str], result: TrialResult) -> None:
    """The trial's log (module docstring): header, settings, its calibration's section, what it printed, its row. Atomic."""
    lines = [f"artic-est batch: trial {result.trial}", SETTINGS + json.dumps(settings, sort_keys=True), *calibration, *result.log,
             RESULT + result.to_json()]
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")


@dataclass(frozen=True)
class LogRecord:
    """A log read back: its settings, its row, its calibration section (header first; empty without one)."""

    settings: dict[str, Any]
    result: TrialResult
    calibration: tuple[str, ...]

    def kept(self) -> tuple[str, ...]:
        """The calibration section for another trial tracked on the same YAML: marked as kept from an earlier run, no copy line."""
        return (*self.calibration[:1], KEPT, *(line for line in self.calibration[1:] if line != KEPT and not line.startswith("copied ")))


def read_log(path: str, trial: str) -> LogRecord | None:
    """The record of a log `write_log` wrote, or None (absent, unreadable, cut short, or not a batch log)."""
    try:
        with open(path, encoding="utf-8") as handle:
            lines = handle.read().splitlines()
        settings = json.loads(next(line for line in lines if line.startswith(SETTINGS))[len(SETTINGS):])
        if not lines[-1].startswith(RESULT) or not isinstance(settings, dict):
            return None
        result = TrialResult.from_json(trial, lines[-1][len(RESULT):])
    except (OSError, UnicodeDecodeError, StopIteration, IndexError, KeyError, TypeError, ValueError, AttributeError):
        return None
    start = next((i for i, line in enumerate(lines) if line.startswith(SECTION + "calibration")), len(lines))
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith((SECTION, RESULT))), len(lines))
    return LogRecord(settings, result, tuple(lines[start:end]))


def track_summary_lines(model, track) -> list[str]:
    """What `artic-est track` prints after tracking (cli.print_track_summary without a truth), its gating warning included."""
    used, gated = int(track.used.sum()), int(track.gated.sum())
    lines = [f"{len(track)} rows, {track.us_per_frame:.1f} µs per marker frame (filter), "
             f"{track.used.sum(axis=1).mean():.1f} of {model.n_markers} markers used on average, {gated} marker samples gated"]
    if gated > 0.2 * max(used + gated, 1):
        lines.append(f"warning: {gated} of {used + gated} visible marker samples were gated: the model does not fit this recording "
                     "well; calibrate it first (artic-est calibrate ... --out calib.yaml, then --config calib.yaml)")
    return lines


# the figure -------------------------------------------------------------------------------------


def plot_trial(path: str, title: str, model, track, rms_m: Mapping[str, float], frame_time: npt.ArrayLike,
               frame_used: npt.ArrayLike) -> tuple[int, int]:
    """One page for a trial (module docstring) from its track; returns the (width, height) written in pixels.

    Args:
        path: The figure (.png, .pdf, .svg), written atomically.
        title: Its title.
        model: The model tracked (units per joint, marker names and noise σ).
        track: The track written (filtered or smoothed).
        rms_m: RMS 3-D residual [m] per marker name (NaN: never used).
        frame_time: (T,) marker frames' times [s].
        frame_used: (T,) markers used per frame.
    """
    from ..files.angles import angle_columns
    from ..plots import AnglesTable, draw_angle, draw_markers_used, new_figure, plot_units, save_figure

    joints = len(model.joint_names)
    columns = 1 if joints <= 6 else 2 if joints <= 16 else 3
    rows = -(-joints // columns)
    figure = new_figure(rows + 2)
    grid = figure.add_gridspec(rows + 2, columns)
    first = None
    if joints:
        table = AnglesTable.from_columns(angle_columns(model, track), degrees=False)
        factor, units = plot_units(table, model)
        for k, name in enumerate(table.joints):
            ax = figure.add_subplot(grid[k // columns, k % columns], sharex=first)
            draw_angle(ax, table.time, table.values[:, k] * factor[k], table.std[:, k] * factor[k], f"{name}\n[{units[k]}]")
            ax.tick_params(labelbottom=False)
            first = first or ax
    if first is not None:
        first.legend(loc="upper right", fontsize="small", ncol=2)
    ax = figure.add_subplot(grid[rows, :], sharex=first)
    draw_markers_used(ax, np.asarray(frame_time, dtype=float), np.asarray(frame_used, dtype=float))
    ax.set_ylim(-0.5, model.n_markers + 0.5)
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    ax = figure.add_subplot(grid[rows + 1, :])
    names = list(model.marker_names)
    rms_mm = 1000 * np.array([rms_m.get(name, math.nan) for name in names], dtype=float)
    x = np.arange(len(names))
    ax.bar(x, np.nan_to_num(rms_mm), color="C2", alpha=0.8, label="RMS residual")
    ax.plot(x, 1000 * math.sqrt(3) * np.asarray(model.marker_std), "_", color="C3", markersize=24, markeredgewidth=2,
            label="√3 σ (the model's noise)")
    for unused in np.flatnonzero(~np.isfinite(rms_mm)):
        ax.text(x[unused], 0, "never used", rotation=90, ha="center", va="bottom", fontsize="small", color="C3")
    ax.set_xticks(x, names)
    ax.set_ylabel("residual\n[mm]")
    ax.legend(loc="upper right", fontsize="small", ncol=2)
    ax.grid(axis="y", alpha=0.3)
    figure.suptitle(title)
    figure.tight_layout()
    return save_figure(figure, path)


# the progress bar -------------------------------------------------------------------------------


class ProgressBar:
    """`[######......] 5/16 trials, 4 ok, 1 failed, 0:42 elapsed` on one line of `stream`, redrawn each second and each trial.

    `line(text)` prints to stdout above the bar. Drawn only when `stream` (default stderr) is a
    terminal, unless `enabled` says; else `line` just prints.
    """

    def __init__(self, total: int, stream: TextIO | None = None, enabled: bool | None = None, width: int = 24) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.total, self.width, self.done, self.failed = total, width, 0, 0
        self.start = time.monotonic()
        self.lock = threading.Lock()
        self.stopped = threading.Event()
        self.ticker: threading.Thread | None = None

    def __enter__(self) -> ProgressBar:
        if self.enabled:
            self.ticker = threading.Thread(target=self._tick, name="progress-bar", daemon=True)
            self.ticker.start()
            with self.lock:
                self._draw()
        return self

    def __exit__(self, *exc) -> None:
        self.stopped.set()
        if self.ticker is not None:
            self.ticker.join()
        if self.enabled:
            with self.lock:
                self.stream.write("\r\x1b[K")
                self.stream.flush()

    def line(self, text: str) -> None:
        """A line on stdout (a finished trial or calibration), the bar redrawn below it."""
        with self.lock:
            if self.enabled:
                self.stream.write("\r\x1b[K")
                self.stream.flush()
            print(text, flush=True)
            self._draw()

    def trial(self, result: TrialResult) -> None:
        """Count a finished trial."""
        with self.lock:
            self.done += 1
            self.failed += not result.ok
            self._draw()

    def _tick(self) -> None:
        while not self.stopped.wait(1.0):
            with self.lock:
                self._draw()

    def _draw(self) -> None:
        if not self.enabled:
            return
        filled = self.width * self.done // max(self.total, 1)
        elapsed = int(time.monotonic() - self.start)
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} trials, {self.done - self.failed} ok, "
                          f"{self.failed} failed, {elapsed // 60}:{elapsed % 60:02d} elapsed\x1b[K")
        self.stream.flush()
