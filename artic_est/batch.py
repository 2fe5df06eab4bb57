"""Many trials at once (`artic-est batch`): each recording tracked as `artic-est track` would, one summary row each.

A trial (`manifest.Trial`: from a glob or a manifest, whose format `manifest` documents) is a
marker file tracked on a model, calibrated first when asked; it writes `DIR/<trial>.csv` (or
.npz / .mot / .sto, by `io.write_angles`). `DIR/summary.csv` has one row per trial, in their order:

    trial, status, frames, seconds, nis_mean, markers_used, rms_<marker>...

- `status`: `ok`, or the one-line reason the trial failed (the others go on);
- `frames`: marker frames read; `seconds`: the trial's wall time, its own calibration included;
- `nis_mean`: the filter's NIS per degree of freedom, sum(nis) / sum(dof) over the frames with an
  update: about 1 when the filter's noise and motion models fit the recording;
- `markers_used`: the mean count of markers the filter used per frame;
- `rms_<marker>` [m]: RMS of the 3-D distance between the measured marker and the model's at the
  filter's estimate after each frame's update, over the frames that used it (about sqrt(3) times
  the per-coordinate noise, less what the fit absorbs; blank if never used).

The metrics are the filter's, with `smooth` too; no number depends on the backend or job count.

Calibration, as `artic-est calibrate` does it (frames "all" of the first `calibration_seconds`,
unless `frames`), then tracking on the written YAML loaded back (as `track --config` loads it):
`calibrate` solves each trial on its own markers, into `<trial>.calib.yaml`; `calibrate_on` solves
once on that recording, into `DIR/calibration.yaml`, for every trial without a calibrate_on of its
own; a manifest row's `calibrate_on` calibrates that row, rows naming the same recording and model
sharing one solve (a `<trial>.calib.yaml` each). A calibration that fails fails the trials that
need it (`calibration on FILE: reason`): none is tracked uncalibrated instead.

Where the work runs: this process (`jobs=1`), `jobs` joblib loky processes, or dask.distributed
(a LocalCluster of `jobs` one-thread worker processes started and stopped here, or the cluster of
a `scheduler`, whose workers must see the same paths). Every file is written atomically: after an
interrupt the workers are stopped, no temporary file is left, no summary is written, and the
finished trials keep their complete files.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ArticError
from .manifest import Trial, check_names, load_model
from .parallel import BACKENDS, Workers
from .sources.base import atomic_output

FORMATS = (".csv", ".npz", ".mot", ".sto")


@dataclass(frozen=True)
class Options:
    """How every trial is processed; the defaults are `artic-est track`'s and `calibrate`'s.

    Attributes:
        calibrate: Calibrate each trial without a calibrate_on on its own markers.
        calibrate_on: A recording to calibrate on once for every trial without its own (implies calibrate).
        frames: Calibration frames, a count or "all" (None: "all" of the first `calibration_seconds`).
        robust: The calibration's robust loss ('huber', 'soft_l1', 'cauchy') or None.
        smooth, degrees: As track's --smooth, --degrees.
        output_hz: As track's --output-hz [Hz] (None: a row per marker frame).
        tune: Scale the jerk model to each recording's first `tune_seconds` [s] (track without --no-tune).
        ext: The angles files' format, one of FORMATS.
        allow_truncated: Read TRC / TSV files shorter than their header says.
        calibration_seconds: Head [s] of a longer recording a calibration uses when `frames` is None.
    """

    calibrate: bool = False
    calibrate_on: str | None = None
    frames: int | str | None = None
    robust: str | None = None
    smooth: bool = False
    degrees: bool = False
    output_hz: float | None = None
    tune: bool = True
    ext: str = ".csv"
    allow_truncated: bool = False
    tune_seconds: float = 20.0
    calibration_seconds: float = 60.0


@dataclass(frozen=True)
class TrialResult:
    """A summary row: `frames` None and the metrics NaN when the trial failed before them; `rms_m` [m] by marker name."""

    trial: str
    status: str
    seconds: float
    frames: int | None = None
    nis_mean: float = math.nan
    markers_used: float = math.nan
    rms_m: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def line(self) -> str:
        """The trial's progress line."""
        if not self.ok:
            return f"{self.trial}: failed: {self.status}"
        return (f"{self.trial}: ok, {self.frames} frames, NIS/dof {self.nis_mean:.2f}, {self.markers_used:.1f} markers used, "
                f"{self.seconds:.1f} s")


def parse_jobs(text: str) -> int:
    """--jobs: a process count >= 1, or 'auto' (one per core)."""
    if text == "auto":
        return os.cpu_count() or 1
    if not re.fullmatch(r"\d+", text) or int(text) < 1:
        raise ArticError(f"--jobs: '{text}' is not a process count; give 1 or more, or auto (one per core)")
    return int(text)


# one trial, in a worker ---------------------------------------------------------------------------


def _reason(error: Exception) -> str:
    text = str(error) if isinstance(error, ArticError) else f"{type(error).__name__}: {error}"
    return " ".join(text.split())


def _read(path: str, model, options: Options):
    """A recording matched to the model's markers, refused as `track` refuses it (nothing seen, implausible scale)."""
    from .sources.files import check_scale, check_visible, read_markers

    data = read_markers(path, names=model.marker_names, allow_truncated=options.allow_truncated)
    check_visible(data, path)
    check_scale(data, model.size_m, path)
    return data


@dataclass(frozen=True)
class _Solve:
    """A calibration to solve: the model (config or URDF), the recording, the calibrated YAML it writes."""

    model: str
    markers: str
    out: str


def _calibrate(job: _Solve, options: Options) -> tuple[str, float]:
    """Solve and write one calibration: ("ok" or why not, wall time [s])."""
    start = time.perf_counter()
    try:
        from .calibration import calibrate
        from .io import write_calibrated_yaml

        model = load_model(job.model)
        data = _read(job.markers, model, options)
        frames = options.frames
        if frames is None:
            frames, data = "all", data.head(options.calibration_seconds)
        elif isinstance(frames, int) and frames > len(data):
            frames = "all"
        result = calibrate(model, data.markers, frames=frames, robust=options.robust, times=data.times)
        write_calibrated_yaml(job.out, result, model.config)
        return "ok", time.perf_counter() - start
    except Exception as error:  # one trial's failure is its row: the batch goes on
        return _reason(error), time.perf_counter() - start


class _Metrics:
    """The summary's numbers, accumulated over the filter's per-frame updates (`track_recording`'s on_estimate)."""

    def __init__(self, model) -> None:
        self.model = model.with_params(model.p)  # a twin: the filter's kinematics buffers stay its own
        self.square = np.zeros(model.n_markers)  # sum of squared 3-D residuals [m^2] per marker
        self.count = np.zeros(model.n_markers, dtype=np.int64)
        self.nis, self.dof, self.used, self.frames = 0.0, 0, 0, 0

    def add(self, estimate, frame: np.ndarray) -> None:
        used = estimate.used
        self.frames += 1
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
        return TrialResult(trial, "ok", seconds, frames, nis, used, dict(zip(self.model.marker_names, rms.tolist())))


def _track(job: tuple[Trial, str, str], options: Options) -> TrialResult:
    """Track (trial, model file, angles file) as `artic-est track` does and write the angles."""
    trial, model_path, out = job
    start = time.perf_counter()
    try:
        from .io import write_angles
        from .tracking import check_output_rate, track_recording, tune_jerk_psd

        model = load_model(model_path)
        data = _read(trial.markers, model, options)
        if options.output_hz is not None:
            check_output_rate(model, float(data.times[-1] - data.times[0]), options.output_hz)
        if options.tune:
            model, _ = tune_jerk_psd(model, data.head(options.tune_seconds))
        metrics = _Metrics(model)
        filtered, smoothed = track_recording(model, data, options.output_hz, options.smooth, on_estimate=metrics.add)
        write_angles(out, model, smoothed if smoothed is not None else filtered, options.degrees)
        return metrics.result(trial.name, len(data), time.perf_counter() - start)
    except Exception as error:  # one trial's failure is its row: the batch goes on
        return TrialResult(trial.name, _reason(error), time.perf_counter() - start)


# an interrupt ----------------------------------------------------------------------------------


def _remove_temporaries(folder: str, stems: set[str]) -> None:
    """Delete what `atomic_output` left of these outputs (`.<stem>.<hex>.tmp<ext>`) when a worker was stopped mid-write."""
    for name in os.listdir(folder):
        match = re.fullmatch(r"\.(.+)\.[0-9a-f]{8}\.tmp(\.\w+)?", name)
        if match and match.group(1) in stems:
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(folder, name))


# the batch --------------------------------------------------------------------------------------


def check_out_dir(out_dir: str | os.PathLike) -> None:
    """ArticError unless `out_dir` is, or can be made, a writable folder (checked before any work; nothing created)."""
    existing = os.path.abspath(out_dir)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise ArticError(f"--out-dir {out_dir}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ArticError(f"--out-dir {out_dir}: {existing} is not writable")


def _check(trials: Sequence[Trial], options: Options, jobs: int, backend: str, scheduler: str | None) -> None:
    """Every argument checked before any work: one line each."""
    if options.ext not in FORMATS:
        raise ArticError(f"format: '{options.ext}' is not an angles format; give one of {', '.join(FORMATS)}")
    if backend not in BACKENDS:
        raise ArticError(f"--backend: '{backend}' is not a backend; give loky or dask")
    if scheduler and backend != "dask":
        raise ArticError("--scheduler needs --backend dask")
    if not isinstance(jobs, int) or jobs < 1:
        raise ArticError(f"--jobs: {jobs!r} is not a process count; give 1 or more")
    if scheduler and jobs != 1:
        raise ArticError("--jobs: with --scheduler the cluster's workers run the trials; leave --jobs out")
    if backend == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ArticError("--backend dask needs dask.distributed: pip install 'artic-est[cluster]'") from None
    check_names(trials, ("summary",) if options.ext == ".csv" else ())
    if options.calibrate_on is not None and not os.path.isfile(options.calibrate_on):
        raise ArticError(f"--calibrate-on: no such file {options.calibrate_on}")
    calibrates = options.calibrate or options.calibrate_on or any(t.calibrate_on for t in trials)
    if (options.frames is not None or options.robust) and not calibrates:
        raise ArticError("--frames and --robust tune the calibration: give --calibrate too")
    shared = sorted({t.model for t in trials if t.calibrate_on is None}) if options.calibrate_on else []
    if len(shared) > 1:
        raise ArticError(f"--calibrate-on: one calibration for trials of {len(shared)} models ({', '.join(shared)}); "
                         "give the rows of the other models a calibrate_on of their own")


def run_batch(
    trials: Sequence[Trial],
    out_dir: str | os.PathLike,
    options: Options = Options(),
    jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[TrialResult]:
    """Calibrate (as asked) and track every trial; write their files and `out_dir/summary.csv`. Returns the rows in trial order.

    Everything is checked first (ArticError, nothing written): names, models, folder, jobs,
    backend, the scheduler reached. Then the calibrations run, then the trials; a trial that
    fails is a row saying why.

    Args:
        trials: What to track (`manifest.glob_trials`, `manifest.read_manifest`).
        out_dir: The folder of every output (created if absent).
        options: How each trial is processed.
        jobs: Processes (loky) or LocalCluster workers (dask).
        backend: "loky" or "dask".
        scheduler: With dask: a scheduler's address (tcp://HOST:PORT) to join instead of a LocalCluster.
        progress: Called with one line per finished calibration and trial.
    """
    trials = [Trial(t.name, os.path.abspath(t.markers), os.path.abspath(t.model), t.calibrate_on and os.path.abspath(t.calibrate_on))
              for t in trials]
    options = replace(options, calibrate_on=options.calibrate_on and os.path.abspath(options.calibrate_on))
    _check(trials, options, jobs, backend, scheduler)
    models = {t.model: load_model(t.model) for t in trials}  # each body loads once here, before any work
    check_out_dir(out_dir)
    out = os.path.abspath(out_dir)
    batch = _Batch(trials, options, out, progress)
    with Workers(jobs, backend, scheduler) as workers:  # a scheduler out of reach is refused before the folder is made
        os.makedirs(out, exist_ok=True)
        if jobs > 1 or backend == "dask":  # compile (or load) the kernels once here, not raced by every worker
            from .ekf import JerkEKF

            JerkEKF(next(iter(models.values()))).warm_up()
        try:
            batch.calibrate(workers)
            batch.track(workers)
        except BaseException:
            workers.__exit__()  # the workers stopped first (a LocalCluster's processes ended), then what they left
            _remove_temporaries(out, {t.name for t in trials} | {f"{t.name}.calib" for t in trials} | {"calibration", "summary"})
            raise
    finished = [r for r in batch.results if r is not None]
    write_summary(os.path.join(out, "summary.csv"), finished, list(dict.fromkeys(n for m in models.values() for n in m.marker_names)))
    return finished


class _Batch:
    """The calibrations the trials need (one solve per model and recording), then the trials, and their rows as they end."""

    def __init__(self, trials: list[Trial], options: Options, out: str, progress: Callable[[str], None] | None) -> None:
        self.trials, self.options, self.out, self.progress = trials, options, out, progress
        self.results: list[TrialResult | None] = [None] * len(trials)
        self.solves: dict[tuple[str, str], _Solve] = {}  # written where its first trial says
        self.needs: dict[str, _Solve] = {}  # trial -> its calibration
        self.solved: dict[str, tuple[str, float]] = {}  # calibrated YAML -> ("ok" or why not, seconds)
        for t in trials:
            source = t.calibrate_on or options.calibrate_on or (t.markers if options.calibrate else None)
            if source is not None:
                name = "calibration.yaml" if t.calibrate_on is None and options.calibrate_on else f"{t.name}.calib.yaml"
                self.needs[t.name] = self.solves.setdefault((t.model, source), _Solve(t.model, source, os.path.join(out, name)))

    def calibrate(self, workers: Workers) -> None:
        order = list(self.solves.values())
        for i, (status, seconds) in workers.map(_calibrate, order, self.options):
            self.solved[order[i].out] = (status, seconds)
            if self.progress is not None:
                what = f"ok -> {order[i].out}" if status == "ok" else f"failed: {status}"
                self.progress(f"calibration on {os.path.basename(order[i].markers)}: {what} ({seconds:.1f} s)")

    def track(self, workers: Workers) -> None:
        tasks, rows = [], []
        for k, t in enumerate(self.trials):
            model = self._model(k, t)
            if model is not None:
                tasks.append((t, model, os.path.join(self.out, t.name + self.options.ext)))
                rows.append(k)
        for i, result in workers.map(_track, tasks, self.options):
            solve = self.needs.get(result.trial)
            if solve is not None and solve.markers == self.trials[rows[i]].markers:  # its own calibration: part of its time
                result = replace(result, seconds=result.seconds + self.solved[solve.out][1])
            self._finish(rows[i], result)

    def _model(self, k: int, t: Trial) -> str | None:
        """The model file trial k is tracked on: its own, its calibrated YAML (another row's solve copied), None if that failed."""
        solve = self.needs.get(t.name)
        if solve is None:
            return t.model
        status, seconds = self.solved[solve.out]
        if status != "ok":
            own = solve.markers == t.markers  # its own recording: the solve's time is the trial's
            self._finish(k, TrialResult(t.name, f"calibration on {solve.markers}: {status}", seconds if own else 0.0))
            return None
        if os.path.basename(solve.out) in ("calibration.yaml", f"{t.name}.calib.yaml"):
            return solve.out
        copy = os.path.join(self.out, f"{t.name}.calib.yaml")
        with open(solve.out, encoding="utf-8") as source, atomic_output(copy) as tmp, open(tmp, "w", encoding="utf-8") as handle:
            handle.write(source.read())
        return copy

    def _finish(self, k: int, result: TrialResult) -> None:
        self.results[k] = result
        if self.progress is not None:
            self.progress(f"[{sum(r is not None for r in self.results)}/{len(self.trials)}] {result.line()}")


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
