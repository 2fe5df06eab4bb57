"""One trial of a batch, as a worker runs it: read, calibrate or track as `artic-est calibrate` / `track` would, measure.

`calibrate_one(Solve, Options)` and `track_one((trial, model, angles file, figure), Options)` are
the functions `parallel.Workers.map` runs (module-level, their arguments dataclasses: they pickle).
Each returns its outcome, never raises for a trial's own failure, and what `calibrate` / `track`
would have printed (the lines of the trial's log, `batch_report`). The metrics are `batch`'s
summary's; no number depends on the backend or job count.
"""

from __future__ import annotations

import contextlib
import math
import time
import traceback
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ArticError
from .manifest import Trial, load_model
from .report import OK, SECTION, TrialResult, plot_trial, track_summary_lines

if TYPE_CHECKING:  # batch imports this module
    from .plan import Options


def _reason(error: Exception) -> str:
    text = str(error) if isinstance(error, ArticError) else f"{type(error).__name__}: {error}"
    return " ".join(text.split())


def _read(path: str, model, options: Options):
    """A recording matched to the model's markers, refused as `track` refuses it (nothing seen, implausible scale)."""
    from ..sources.files import check_scale, check_visible, read_markers

    data = read_markers(path, names=model.marker_names, allow_truncated=options.allow_truncated)
    check_visible(data, path)
    check_scale(data, model.size_m, path)
    return data


@dataclass(frozen=True)
class Solve:
    """A calibration to solve: the model (config or URDF), the recording, the calibrated YAML it writes."""

    model: str
    markers: str
    out: str


@contextlib.contextmanager
def _warnings_into(lines: list[str]) -> Iterator[None]:
    """The Python warnings raised inside, once each, appended to `lines` as `warning: ...` (for the trial's log)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        try:
            yield
        finally:
            lines += dict.fromkeys(f"warning: {w.category.__name__}: {w.message}" for w in caught)


def _error_lines(error: Exception) -> list[str]:
    """The log's account of a failure: the reason, and the traceback of an unexpected error (not an ArticError)."""
    if isinstance(error, ArticError):
        return [f"error: {_reason(error)}"]
    return [f"error: {_reason(error)}", *"".join(traceback.format_exception(error)).rstrip().splitlines()]


def calibrate_one(job: Solve, options: Options) -> tuple[str, float, tuple[str, ...]]:
    """Solve and write one calibration: ("ok" or why not, wall time [s], its log section as `calibrate` prints it)."""
    start = time.perf_counter()
    lines: list[str] = []
    try:
        from ..calibration import calibrate
        from ..files.angles import write_calibrated_yaml

        with _warnings_into(lines):
            model = load_model(job.model)
            data = _read(job.markers, model, options)
            frames = options.frames
            if frames is None:
                span = float(data.times[-1] - data.times[0])
                if span > options.calibration_seconds:
                    lines.append(f"calibrating from the first {options.calibration_seconds:g} s of {span:.0f} s "
                                 "(--frames all for every frame)")
                frames, data = "all", data.head(options.calibration_seconds)
            elif isinstance(frames, int) and frames > len(data):
                lines.append(f"warning: --frames {frames} is more than the recording's {len(data)} frames; using all of them")
                frames = "all"
            result = calibrate(model, data.markers, frames=frames, robust=options.robust, times=data.times)
            lines += result.summary().splitlines()
            write_calibrated_yaml(job.out, result, model.config)
            lines.append(f"wrote {job.out}")
        status = OK
    except Exception as error:  # one trial's failure is its row: the batch goes on
        status = _reason(error)
        lines += _error_lines(error)
    seconds = time.perf_counter() - start
    head = f"{SECTION}calibration on {job.markers} ({job.model}) -> {job.out}: {'ok' if status == OK else 'failed'} ({seconds:.1f} s)"
    return status, seconds, (head, *lines)


class Metrics:
    """The summary's numbers, accumulated over the filter's per-frame updates (`track_recording`'s on_estimate)."""

    def __init__(self, model) -> None:
        self.model = model.with_params(model.p)  # a twin: the filter's kinematics buffers stay its own
        self.square = np.zeros(model.n_markers)  # sum of squared 3-D residuals [m^2] per marker
        self.count = np.zeros(model.n_markers, dtype=np.int64)
        self.nis, self.dof, self.used, self.frames = 0.0, 0, 0, 0
        self.times: list[float] = []  # per frame [s], and the markers it used: the figure's
        self.counts: list[int] = []

    def add(self, estimate, frame: np.ndarray) -> None:
        used = estimate.used
        self.frames += 1
        self.times.append(estimate.time)
        self.counts.append(int(used.sum()))
        self.used += int(used.sum())
        self.nis, self.dof = self.nis + float(estimate.nis), self.dof + int(estimate.dof)
        if used.any():
            residual = frame[used] - self.model.positions(estimate.q)[used]  # (k, 3) [m]
            self.square[used] += np.sum(residual**2, axis=1)
            self.count[used] += 1

    def result(self, trial: str, frames: int, seconds: float) -> TrialResult:
        rms = np.where(self.count > 0, np.sqrt(self.square / np.maximum(self.count, 1)), np.nan)
        nis = self.nis / self.dof if self.dof else math.nan
        used = self.used / max(self.frames, 1)
        return TrialResult(trial, OK, seconds, frames, nis, used, dict(zip(self.model.marker_names, rms.tolist())))


def track_one(job: tuple[Trial, str, str, str | None], options: Options) -> TrialResult:
    """Track (trial, model file, angles file, figure or None) as `artic-est track` does; write the angles (and the figure).

    The row's `log` is what `track` would have printed (the error when it failed).
    """
    trial, model_path, out, figure = job
    start = time.perf_counter()
    lines = [f"{SECTION}tracking {trial.markers} on {model_path}"]
    try:
        from ..files.angles import write_angles
        from ..tracking.recording import check_output_rate, chosen_refine, track_recording, tune_jerk_psd

        with _warnings_into(lines):
            model = load_model(model_path)
            data = _read(trial.markers, model, options)
            if options.output_hz is not None:
                check_output_rate(model, float(data.times[-1] - data.times[0]), options.output_hz)
            if options.tune:
                model, scale = tune_jerk_psd(model, data.head(options.tune_seconds))
                lines.append(f"jerk_psd x {scale:.3g}: the motion model scaled to this recording by maximum likelihood "
                             "(--no-tune: as configured)")
            refine, notice = chosen_refine(model, options.refine)
            if notice:
                lines.append(notice)
            metrics = Metrics(model)
            filtered, smoothed = track_recording(model, data, options.output_hz, options.smooth, on_estimate=metrics.add, refine=refine)
            result = smoothed if smoothed is not None else filtered
            lines += track_summary_lines(model, result)
            write_angles(out, model, result, options.degrees, data=data)
            lines.append(f"wrote {out}")
            row = metrics.result(trial.name, len(data), 0.0)
            if figure is not None:
                title = (f"{trial.name} ({model.config.name}): {row.frames} frames, NIS/dof {row.nis_mean:.2f}, "
                         f"{row.markers_used:.1f} of {model.n_markers} markers used")
                plot_trial(figure, title, model, result, row.rms_m, metrics.times, metrics.counts)
                lines.append(f"wrote {figure}")
        return replace(row, seconds=time.perf_counter() - start, log=tuple(lines))
    except Exception as error:  # one trial's failure is its row: the batch goes on
        return TrialResult(trial.name, _reason(error), time.perf_counter() - start, log=(*lines, *_error_lines(error)))
