"""Many trials at once (`artic-est batch`): each recording tracked as `artic-est track` would, one summary row each.

A trial (`manifest.Trial`: from a glob or a manifest, whose format `manifest` documents) is a
marker file tracked on a model, calibrated first when asked; it writes `DIR/<trial>.csv` (or
.npz / .mot / .sto / .c3d, by `io.write_angles`). `DIR/summary.csv` has one row per trial, in their order:

    trial, status, frames, seconds, nis_mean, markers_used, rms_<marker>...

- `status`: `ok`, `ok (up to date)` (a re-run skipped it: the row is its log's, "Re-runs" below),
  or the one-line reason the trial failed (the others go on);
- `frames`: marker frames read; `seconds`: the trial's wall time, its own calibration included (a
  skipped trial's: that of the run that made its outputs);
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

Beside its angles each trial leaves `DIR/<trial>.log`, what `track` and `calibrate` would have
printed for it (the reason when it failed), and with `plots` a one-page figure `DIR/<trial>.png`
(or .pdf / .svg): `batch_report` describes both.

Re-runs: a trial is skipped, its row read back from its log with the status `ok (up to date)`,
when its last run was ok, its log records this run's settings (its files and every option that
shapes its outputs, `ext` and `plots` aside), and its outputs are up to date: each of them (its
angles, the calibration YAML it is tracked on and the solve's YAML that one copies, its figure when
`plots` asks, its log) exists and is no older than any of its inputs (its markers, its model's config and
URDF, the recording it is calibrated on), the log being the newest. Any other trial is redone, on
the calibration already there when a trial using it vouches for it (that trial's log ok, with this
run's settings, no older than the calibration, the calibration no older than its recording and
model), else on a new solve. So a second run redoes nothing (and starts no workers), a markers file
touched redoes that trial only, and a changed option redoes them all; `force` redoes everything.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

from ..errors import ArticError
from ..sources.base import atomic_output
from .manifest import Trial, check_names, load_model
from .parallel import BACKENDS, Workers
from .report import OK, UP_TO_DATE, TrialResult, read_log, write_log, write_summary
from .trial import Solve, calibrate_one, track_one

FORMATS = (".csv", ".npz", ".mot", ".sto", ".c3d")  # .c3d: markers, model markers and angles per frame (marker_results)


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
        refine: Refine the model on each recording first (track's --refine / --no-refine); None: as track, when
            the model was calibrated from N frames by the joint solve (`tracking.recording.refines_by_default`).
        ext: The angles files' format, one of FORMATS.
        plots: A figure per trial in this format (".png", ".pdf", ".svg"; `batch_report.plot_trial`), or None.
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
    refine: bool | None = None
    ext: str = ".csv"
    plots: str | None = None
    allow_truncated: bool = False
    tune_seconds: float = 20.0
    calibration_seconds: float = 60.0


def parse_jobs(text: str) -> int:
    """`jobs` as text: a process count >= 1, or 'auto' (one per core)."""
    if text == "auto":
        return os.cpu_count() or 1
    if not re.fullmatch(r"\d+", text) or int(text) < 1:
        raise ArticError(f"jobs: '{text}' is not a process count; give 1 or more, or auto (one per core)")
    return int(text)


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
        raise ArticError(f"out_dir {out_dir}: {existing} is a file, not a folder; give a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ArticError(f"out_dir {out_dir}: {existing} is not writable; give a folder you may write in")


def _check(trials: Sequence[Trial], options: Options, jobs: int, backend: str, scheduler: str | None) -> None:
    """Every argument checked before any work: one line each."""
    if options.ext not in FORMATS:
        raise ArticError(f"ext: '{options.ext}' is not an angles format; give one of {', '.join(FORMATS)}")
    if options.ext == ".c3d" and options.output_hz is not None:
        raise ArticError("output_hz: a .c3d of results has one row per marker frame; leave `output_hz` out or give another `ext`")
    from ..plots import FORMATS as FIGURES

    if options.plots is not None and options.plots not in FIGURES:
        raise ArticError(f"plots: '{options.plots}' is not a figure format; give one of {', '.join(FIGURES)}")
    if backend not in BACKENDS:
        raise ArticError(f"backend: '{backend}' is not a backend; give loky or dask")
    if scheduler and backend != "dask":
        raise ArticError("scheduler needs `backend` dask")
    if not isinstance(jobs, int) or jobs < 1:
        raise ArticError(f"jobs: {jobs!r} is not a process count; give 1 or more")
    if scheduler and jobs != 1:
        raise ArticError("jobs: with a `scheduler` the cluster's workers run the trials; leave `jobs` at 1")
    if backend == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ArticError("backend dask needs dask.distributed: pip install 'artic-est[cluster]'") from None
    check_names(trials, ("summary",) if options.ext == ".csv" else ())
    if options.calibrate_on is not None and not os.path.isfile(options.calibrate_on):
        raise ArticError(f"calibrate_on: no such file {options.calibrate_on}")
    calibrates = options.calibrate or options.calibrate_on or any(t.calibrate_on for t in trials)
    if (options.frames is not None or options.robust) and not calibrates:
        raise ArticError("frames and `robust` tune the calibration: give `calibrate` too")
    shared = sorted({t.model for t in trials if t.calibrate_on is None}) if options.calibrate_on else []
    if len(shared) > 1:
        raise ArticError(f"calibrate_on: one calibration for trials of {len(shared)} models ({', '.join(shared)}); "
                         "give the rows of the other models a calibrate_on of their own")


def run_batch(
    trials: Sequence[Trial],
    out_dir: str | os.PathLike,
    options: Options = Options(),
    jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
    on_trial: Callable[[TrialResult], None] | None = None,
    force: bool = False,
    inputs: Sequence[str | os.PathLike] = (),
) -> list[TrialResult]:
    """Calibrate (as asked) and track every trial; write their files and `out_dir/summary.csv`. Returns the rows in trial order.

    Everything is checked first (ArticError, nothing written): names, models, folder, jobs,
    backend, the scheduler reached, no output over an input (`inputs`). Then the trials up to date
    are skipped (module docstring, "Re-runs"), the calibrations run, then the other trials; a trial
    that fails is a row saying why.

    Args:
        trials: What to track (`manifest.glob_trials`, `manifest.read_manifest`).
        out_dir: The folder of every output (created if absent).
        options: How each trial is processed.
        jobs: Processes (loky) or LocalCluster workers (dask).
        backend: "loky" or "dask".
        scheduler: With dask: a scheduler's address (tcp://HOST:PORT) to join instead of a LocalCluster.
        progress: Called with one line per finished calibration and trial.
        on_trial: Called with each trial's row as it ends (skipped ones first), before its progress line.
        force: Redo every trial and calibration, up to date or not.
        inputs: Other files the batch reads (its manifest), which no output may overwrite, as none may
            overwrite a trial's markers, model (config, URDF) or the recording it is calibrated on.
    """
    trials = [Trial(t.name, os.path.abspath(t.markers), os.path.abspath(t.model), t.calibrate_on and os.path.abspath(t.calibrate_on))
              for t in trials]
    options = replace(options, calibrate_on=options.calibrate_on and os.path.abspath(options.calibrate_on))
    _check(trials, options, jobs, backend, scheduler)
    models = {t.model: load_model(t.model) for t in trials}  # each body loads once here, before any work
    check_out_dir(out_dir)
    out = os.path.abspath(out_dir)
    batch = _Batch(trials, options, out, models, progress, on_trial)
    batch.check_inputs_kept([os.fspath(p) for p in inputs])
    batch.skip(force)
    if None in batch.results:  # something to do
        with Workers(jobs, backend, scheduler) as workers:  # a scheduler out of reach is refused before the folder is made
            os.makedirs(out, exist_ok=True)
            from ..kernels import compiled

            if (jobs > 1 or backend == "dask") and not compiled():  # compiled once here, not raced by every worker (once
                from ..tracking.ekf import JerkEKF  # cached, each worker loads its own copy: loading one here would only delay them)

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


def _mtimes(paths: Sequence[str]) -> list[int | None]:
    def mtime(path: str) -> int | None:
        try:
            return os.stat(path).st_mtime_ns
        except OSError:
            return None

    return [mtime(p) for p in paths]


def _up_to_date(outputs: Sequence[str], inputs: Sequence[str]) -> bool:
    """Every output exists, none is older than an input (make's rule; an input that vanished counts not), the last the newest."""
    made, used = _mtimes(outputs), [t for t in _mtimes(inputs) if t is not None]
    if not made or None in made:
        return False
    times = [t for t in made if t is not None]
    return min(times) >= max(used, default=0) and times[-1] == max(times)


class _Batch:
    """The calibrations the trials need (one solve per model and recording), then the trials, and their rows as they end."""

    def __init__(self, trials: list[Trial], options: Options, out: str, models: dict[str, Any],
                 progress: Callable[[str], None] | None, on_trial: Callable[[TrialResult], None] | None) -> None:
        self.trials, self.options, self.out, self.progress, self.on_trial = trials, options, out, progress, on_trial
        self.model_files = {path: list(dict.fromkeys([path, os.path.abspath(model.config.urdf)])) for path, model in models.items()}
        self.results: list[TrialResult | None] = [None] * len(trials)
        self.solves: dict[tuple[str, str], Solve] = {}  # written where its first trial says
        self.needs: dict[str, Solve] = {}  # trial -> its calibration
        self.solved: dict[str, tuple[str, float, tuple[str, ...]]] = {}  # calibrated YAML -> ("ok" or why not, seconds, log section)
        self.sections: dict[str, list[str]] = {}  # trial -> its log's calibration section
        for t in trials:
            source = t.calibrate_on or options.calibrate_on or (t.markers if options.calibrate else None)
            if source is not None:
                name = "calibration.yaml" if t.calibrate_on is None and options.calibrate_on else f"{t.name}.calib.yaml"
                self.needs[t.name] = self.solves.setdefault((t.model, source), Solve(t.model, source, os.path.join(out, name)))

    def _file(self, t: Trial, ext: str) -> str:
        return os.path.join(self.out, t.name + ext)

    def _calibration(self, t: Trial, solve: Solve) -> str:
        """The calibrated YAML trial t is tracked on: the solve's own, or `<trial>.calib.yaml` copied from another row's."""
        return solve.out if os.path.basename(solve.out) in ("calibration.yaml", f"{t.name}.calib.yaml") else self._file(t, ".calib.yaml")

    def settings(self, t: Trial) -> dict[str, Any]:
        """What shapes trial t's outputs besides its files' contents: its log records it, a re-run compares it."""
        solve = self.needs.get(t.name)
        shaping = {k: v for k, v in asdict(self.options).items() if k not in ("ext", "plots")}
        return {"markers": t.markers, "model": t.model, "calibrated_on": solve and solve.markers, **shaping}

    def outputs(self, t: Trial) -> list[str]:
        """The files trial t writes: its calibration (the solve's, then its copy), angles, figure, and its log last."""
        solve = self.needs.get(t.name)
        made = [*([solve.out, self._calibration(t, solve)] if solve else []), self._file(t, self.options.ext),
                *([self._file(t, self.options.plots)] if self.options.plots else []), self._file(t, ".log")]
        return list(dict.fromkeys(made))

    def check_inputs_kept(self, inputs: Sequence[str]) -> None:
        """ArticError, before anything is written, if an output would overwrite an input (run_batch's `inputs`)."""

        def key(path: str) -> str:  # one file however it is named (a symbolic link, a case-blind file system)
            return os.path.normcase(os.path.realpath(path))

        read: dict[str, str] = {key(p): f"an input, {p}" for p in inputs}
        for t in self.trials:
            solve = self.needs.get(t.name)
            read.setdefault(key(t.markers), f"the markers of trial '{t.name}', {t.markers}")
            for path in self.model_files[t.model]:
                read.setdefault(key(path), f"the model of trial '{t.name}', {path}")
            if solve is not None:
                read.setdefault(key(solve.markers), f"the recording trial '{t.name}' is calibrated on, {solve.markers}")
        written = [(f"trial '{t.name}'", path) for t in self.trials for path in self.outputs(t)]
        for who, path in [*written, ("the batch", os.path.join(self.out, "summary.csv"))]:
            if key(path) in read:
                raise ArticError(f"{who}: would write {path} over {read[key(path)]}; give another `out_dir`, apart from the inputs")

    def skip(self, force: bool) -> None:
        """Finish the trials up to date with their logs' rows; keep the calibrations a log vouches for (module docstring)."""
        if force:
            return
        good = {}  # trial -> its log, when its last run was ok with this run's settings
        for t in self.trials:
            record = read_log(self._file(t, ".log"), t.name)
            if record is not None and record.result.ok and record.settings == json.loads(json.dumps(self.settings(t))):  # as read back
                good[t.name] = record
        current = set()
        for t in self.trials:
            solve = self.needs.get(t.name)
            used = [t.markers, *self.model_files[t.model], *([solve.markers] if solve else [])]
            if t.name in good and _up_to_date(self.outputs(t), used):
                current.add(t.name)
        for solve in self.solves.values():
            users = [t for t in self.trials if self.needs.get(t.name) is solve]
            inputs = [solve.markers, *self.model_files[solve.model]]
            fresh = [t for t in users if t.name in good and _up_to_date([solve.out, self._file(t, ".log")], inputs)]
            if fresh:
                self.solved[solve.out] = (OK, 0.0, good[fresh[0].name].kept())
            else:
                current -= {t.name for t in users}
        for k, t in enumerate(self.trials):
            if t.name in current:
                self._finish(k, replace(good[t.name].result, status=UP_TO_DATE), log=False)

    def calibrate(self, workers: Workers) -> None:
        order = [s for s in self.solves.values() if s.out not in self.solved]
        for i, (status, seconds, lines) in workers.map(calibrate_one, order, self.options):
            self.solved[order[i].out] = (status, seconds, lines)
            if self.progress is not None:
                what = f"ok -> {order[i].out}" if status == "ok" else f"failed: {status}"
                self.progress(f"calibration on {os.path.basename(order[i].markers)}: {what} ({seconds:.1f} s)")

    def track(self, workers: Workers) -> None:
        tasks, rows = [], []
        for k, t in enumerate(self.trials):
            model = None if self.results[k] is not None else self._model(k, t)
            if model is not None:
                tasks.append((t, model, self._file(t, self.options.ext), self.options.plots and self._file(t, self.options.plots)))
                rows.append(k)
        for i, result in workers.map(track_one, tasks, self.options):
            solve = self.needs.get(result.trial)
            if solve is not None and solve.markers == self.trials[rows[i]].markers:  # its own calibration: part of its time
                result = replace(result, seconds=result.seconds + self.solved[solve.out][1])
            self._finish(rows[i], result)

    def _model(self, k: int, t: Trial) -> str | None:
        """The model file trial k is tracked on: its own, its calibrated YAML (another row's solve copied), None if that failed."""
        solve = self.needs.get(t.name)
        if solve is None:
            return t.model
        status, seconds, section = self.solved[solve.out]
        self.sections[t.name] = list(section)
        if status != "ok":
            own = solve.markers == t.markers  # its own recording: the solve's time is the trial's
            self._finish(k, TrialResult(t.name, f"calibration on {solve.markers}: {status}", seconds if own else 0.0))
            return None
        calibration = self._calibration(t, solve)
        if calibration != solve.out:
            with open(solve.out, encoding="utf-8") as source, atomic_output(calibration) as tmp, open(tmp, "w", encoding="utf-8") as handle:
                handle.write(source.read())
            self.sections[t.name].append(f"copied {solve.out} to {calibration}")
        return calibration

    def _finish(self, k: int, result: TrialResult, log: bool = True) -> None:
        self.results[k] = result
        if log:
            t = self.trials[k]
            write_log(self._file(t, ".log"), self.settings(t), self.sections.get(t.name, []), result)
        if self.on_trial is not None:
            self.on_trial(result)
        if self.progress is not None:
            self.progress(f"[{sum(r is not None for r in self.results)}/{len(self.trials)}] {result.line()}")
