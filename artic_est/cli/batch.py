"""`artic-est batch`: track many recordings (a glob or a manifest), calibrated if asked, in parallel; a summary.csv."""

from __future__ import annotations

import argparse
import os
import sys

from ..errors import ArticError
from .calibrate import DEFAULT_CALIBRATION_S, frame_count
from .common import TUNE_SECONDS, add_model_arguments, command, flag_names, plugin_path

FLAGS = {"out_dir": "--out-dir", "jobs": "--jobs", "backend": "--backend", "scheduler": "--scheduler", "calibrate": "--calibrate",
         "calibrate_on": "--calibrate-on", "frames": "--frames", "robust": "--robust", "output_hz": "--output-hz", "ext": "--format",
         "plots": "--plots", "patterns": "--markers", "model": "--config"}
"""The library's names of batch's arguments (`batch.run_batch`, `batch.Options`, `manifest`) -> its flags, for its errors."""


def _batch_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser, required=False)
    trials = parser.add_mutually_exclusive_group(required=True)
    trials.add_argument("--markers", nargs="+", metavar="GLOB", help="recordings, e.g. 'data/*.c3d' ('**' spans folders); "
                        "each is a trial named by its file's stem")
    trials.add_argument("--manifest", metavar="FILE", help="a CSV or YAML listing trials: trial, markers, and optionally config, "
                        "calibrate_on (paths relative to it; see the README)")
    flag = parser.add_argument
    flag("--out-dir", required=True, metavar="DIR", help="folder for <trial>.csv (or --format), <trial>.log, <trial>.calib.yaml, "
         "<trial>.png (--plots) and summary.csv")
    flag("--format", choices=("csv", "npz", "mot", "sto", "c3d"), default="csv",
         help="results files' format (default csv; c3d: the markers, the model's markers and the angles)")
    flag("--calibrate", action="store_true", help="calibrate each trial on its own markers first (as calibrate), then track it")
    flag("--calibrate-on", metavar="FILE", help="calibrate once on this recording (DIR/calibration.yaml) and track every trial with it")
    flag("--frames", type=frame_count, default=None, metavar="N|all",
         help="calibration frames, as calibrate's (default: all of the first 60 s)")
    flag("--robust", nargs="?", const="huber", choices=["huber", "soft_l1", "cauchy"], default=None,
         help="the calibration's robust loss, as calibrate's")
    flag("--smooth", action="store_true", help="write the RTS-smoothed estimates")
    flag("--degrees", action="store_true", help="angles and their stds in degrees (default rad)")
    flag("--output-hz", type=float, metavar="HZ", help="one row per 1/HZ s (default: one row per marker frame)")
    flag("--no-tune", action="store_true", help="keep the config's jerk_psd (default: tuned to each recording, as track)")
    flag("--refine", action=argparse.BooleanOptionalAction, default=None, help="refine the model on each recording first, as "
         "track's --refine (default, as track: when the model was calibrated from N frames by the joint solve)")
    flag("--allow-truncated", action="store_true", help="read .trc / .tsv files with fewer rows than their header announces")
    flag("--plots", nargs="?", const="png", choices=("png", "pdf", "svg"), default=None, metavar="png|pdf|svg",
         help="a one-page figure per trial, DIR/<trial>.png (or pdf, svg): angles with ±2σ, markers used per frame, residual per marker")
    flag("--force", action="store_true", help="redo every trial (default: skip those whose outputs are newer than their inputs, "
         "made with the same flags: their rows say 'ok (up to date)')")
    flag("--jobs", default="1", metavar="N|auto", help="trials at once: processes, or dask workers (default 1: in this process; "
         "auto: one per core)")
    flag("--backend", choices=("loky", "dask"), default="loky", help="joblib's loky processes (default) or dask.distributed")
    flag("--scheduler", metavar="URL", help="with --backend dask: join this scheduler (tcp://HOST:PORT) instead of a local cluster")


@command("batch", "track many recordings (a glob or a manifest), calibrated if asked, in parallel; a summary.csv of them all",
         _batch_arguments)
def run_batch_command(args: argparse.Namespace) -> int:
    with flag_names(FLAGS):
        return _run_batch(args)


def _run_batch(args: argparse.Namespace) -> int:
    from ..batch.manifest import glob_trials, read_manifest
    from ..batch.plan import Options, parse_jobs, run_batch
    from ..batch.report import UP_TO_DATE, ProgressBar
    from ..kernels import compiled

    jobs = parse_jobs(args.jobs)
    if args.output_hz is not None and not args.output_hz > 0:
        raise ArticError(f"--output-hz: {args.output_hz} is not a positive rate in Hz; give e.g. 1000")
    model = args.config or args.urdf or (str(plugin_path(args.plugin)) if args.plugin else None)
    if args.manifest:
        trials = read_manifest(args.manifest, model)
    elif model is None:
        raise ArticError("--markers: give the model too, --config, --urdf or --plugin")
    else:
        trials = glob_trials(args.markers, model)
    options = Options(calibrate=args.calibrate, calibrate_on=args.calibrate_on, frames=args.frames, robust=args.robust,
                      smooth=args.smooth, degrees=args.degrees, output_hz=args.output_hz, tune=not args.no_tune, refine=args.refine,
                      ext=f".{args.format}",
                      allow_truncated=args.allow_truncated, tune_seconds=TUNE_SECONDS, calibration_seconds=DEFAULT_CALIBRATION_S,
                      plots=args.plots and f".{args.plots}")
    if not compiled():
        print("compiling the filter's kernels with numba (first run only, about 20 s)", file=sys.stderr, flush=True)
    with ProgressBar(len(trials)) as bar:  # on stderr when it is a terminal; the lines on stdout
        results = run_batch(trials, args.out_dir, options, jobs, args.backend, args.scheduler, bar.line, bar.trial, force=args.force,
                            inputs=[args.manifest] if args.manifest else [])
    failed = sum(not r.ok for r in results)
    summary = os.path.join(args.out_dir, "summary.csv")
    if failed:
        print(f"error: {failed} of {len(results)} trials failed (their rows in {summary} say why)", file=sys.stderr)
        return 1
    kept = sum(r.status == UP_TO_DATE for r in results)
    print(f"{len(results)} trials ok{f' ({kept} up to date)' if kept else ''} -> {summary}")
    return 0
