"""`artic-est track`: joint angles from a recording (or the embedded simulated demo), or live from a --source, then written.

Also its live flags (--source, --publish), displays (--viz, --replay) and figure (--plot).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..errors import ArticError
from .common import (
    TUNE_SECONDS,
    StopOnSignals,
    add_model_arguments,
    add_reading_arguments,
    command,
    flag_names,
    labelled,
    load_model,
    progress_bar,
    read_recording,
)

CONFIG_RATE = object()  # `--output-hz` given without a value: the config's rates.predict_hz
SOURCE_FLAGS = {"url": "--source", "resolve_timeout": "--resolve-timeout", "order": "--lsl-order", "unlabelled": "--unlabelled"}
"""The names a live source's errors give its arguments (`sources.live.open_source`, LslSource's `order`) -> track's flags."""

if TYPE_CHECKING:  # the heavy modules load in the commands that use them: --help stays fast
    import numpy as np

    from ..body.model import MarkerModel
    from ..tracking.recording import Track
    from ..viz import LiveView, MeshcatServer

EMBEDDED_DEMO: dict[str, Any] = {"seconds": 10.0, "rate": 480.0, "noise": 0.003, "occlusion": 0.1, "seed": 0}


def _track_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    flag = parser.add_argument
    flag("--markers", metavar="FILE", help="recording (.c3d .trc .tsv .csv .npz); without it: a simulated recording "
         "(10 s, 480 Hz, 3 mm noise, 10 %% occlusion) tracked against its truth")
    add_reading_arguments(parser)
    flag("--out", default="angles.csv", metavar="FILE", help="angles .csv or .npz, or for OpenSim .mot (degrees) or .sto "
         "(degrees, with stds), or .c3d: the recording's markers, the model's <name>_model markers and the joint angles "
         "(degrees, POINT:ANGLES), one row per marker frame (default angles.csv)")
    flag("--filled", metavar="FILE", help="also write the markers gap-filled by the model (.trc .c3d .csv .npz; the smoother's "
         "with --smooth), and beside it <stem>.filled.npz: filled (T, M) True where predicted, std (T, M, 3) [m] of the prediction")
    flag("--smooth", action="store_true", help="write the RTS-smoothed estimates (offline)")
    flag("--degrees", action="store_true", help="angles and their stds in degrees (default rad)")
    flag("--output-hz", type=float, nargs="?", const=CONFIG_RATE, metavar="HZ",
         help="one row per 1/HZ s; --output-hz alone: the config's rates.predict_hz (default: one row per marker frame)")
    flag("--no-tune", action="store_true", help="keep the config's jerk_psd (default: scale it to the recording by "
         "maximum likelihood over its first 20 s)")
    flag("--refine", action=argparse.BooleanOptionalAction, default=None,
         help="also refine the model's parameters from the markers, the calibration's posterior their prior: on a file, the "
         "whole-recording fit on its first 60 s, then tracked with them; live, online (default: on for a file when the model was "
         "calibrated from N frames by the joint solve, `calibrate --frames N`, whose bias its covariance does not carry; else off)")
    flag("--consider", action=argparse.BooleanOptionalAction, default=None,
         help="carry a calibrated YAML's parameter covariance into the filter, so the stds include what the calibration left "
         "uncertain (Schmidt-Kalman; about 10x the plain filter's cost; default: on for a file, off live)")
    add_live_arguments(parser)


def print_track_summary(model: MarkerModel, track: Track, errors: np.ndarray | None) -> None:
    """The speed and markers used (a gating warning on stderr), then per tangent coordinate its RMSE (deg or mm) and 2σ coverage."""
    from ..batch.report import track_summary_lines
    from ..body.joints import DISPLAY
    from ..tracking.scoring import score_track

    speed, *warnings = track_summary_lines(model, track)
    print(speed)
    for line in warnings:
        print(line, file=sys.stderr)
    if errors is None:
        return
    print(f"{'coordinate':<16} {'RMSE':>8} {'unit':<4} {'2σ coverage':>12}")
    for score in score_track(model, track, errors):
        scale, unit = DISPLAY["m" if score.linear else "rad"]
        print(f"{score.name:<16} {score.rmse * scale:8.2f} {unit:<4} {score.coverage:12.3f}")


@command("track", "estimate joint angles from markers (the main job)", _track_arguments)
def run_track(args: argparse.Namespace) -> int:
    from ..files.angles import check_angles_path, write_angles
    from ..sources.sim import read_truth, simulate, truth_path
    from ..tracking.recording import check_output_rate, chosen_refine, track_recording, tracking_errors, tune_jerk_psd

    check_angles_path(args.out)  # outputs and rates refused before any work
    per_frame = ([f"--out {args.out}"] if args.out.lower().endswith(".c3d") else []) + ([f"--filled {args.filled}"] if args.filled else [])
    if args.filled:
        from ..files.marker_results import check_filled_path

        with flag_names({"path": "--filled"}):
            check_filled_path(args.filled, keep=(args.out, args.markers))
    if args.source and per_frame:
        raise ArticError(f"{per_frame[0]}: holds the recording's markers; track a recording (--markers), not a live --source")
    if args.plot:
        from ..plots import check_figure_path

        check_figure_path(args.plot)
    if args.output_hz not in (None, CONFIG_RATE) and not args.output_hz > 0:
        raise ArticError(f"--output-hz: {args.output_hz} is not a positive rate in Hz; give e.g. 1000")
    model = load_model(args)
    if args.output_hz == CONFIG_RATE:
        args.output_hz = model.predict_hz  # the rate a controller predicts at between frames
    check_live_arguments(args)
    if args.source:
        return run_track_live(args, model)
    truth = None
    if args.markers:
        data = read_recording(args, model)
        if args.output_hz is not None:
            check_output_rate(model, float(data.times[-1] - data.times[0]), args.output_hz, "--output-hz")  # before any work
        if os.path.isfile(truth_path(args.markers)):
            truth = read_truth(truth_path(args.markers))
    else:
        data, truth = simulate(model, **EMBEDDED_DEMO)
        print(f"simulated {len(data)} frames of {model.config.name} ({model.n_markers} markers): "
              f"{EMBEDDED_DEMO['noise'] * 1000:g} mm noise, {EMBEDDED_DEMO['occlusion']:.0%} occlusion")
    if not args.markers and (args.unlabelled or args.relabel):
        data = labelled(model, data, args.relabel)
    if per_frame:
        from ..files.marker_results import check_frame_grid

        with flag_names({"output_hz": "--output-hz"}):
            for what in per_frame:
                check_frame_grid(model, data.times, args.output_hz, what)  # one row per marker frame: before any work
    if not args.no_tune:
        model, scale = tune_jerk_psd(model, data.head(TUNE_SECONDS))
        print(f"jerk_psd x {scale:.3g}: the motion model scaled to this recording by maximum likelihood (--no-tune: as configured)")
    args.refine, notice = chosen_refine(model, args.refine)
    if notice:
        print(notice)
    with Viewers(args, model) as viewers:
        filtered, smoothed = track_recording(model, data, args.output_hz, args.smooth, progress_bar("tracking"), viewers.on_estimate,
                                             refine=args.refine, consider=args.consider)
    result = smoothed if smoothed is not None else filtered
    model = result.model or model  # what it was tracked with (--refine: the refined model): its markers are the results'
    errors = None if truth is None else tracking_errors(model, result, truth.time, truth.q)
    print_track_summary(model, result, errors)
    write_angles(args.out, model, result, args.degrees, data=data)
    print(f"wrote {args.out}")
    if args.filled:
        from ..files.marker_results import fill_markers, filled_flags_path, write_filled

        filled = fill_markers(model, result, data)
        write_filled(args.filled, filled)
        print(f"wrote {args.filled} ({int(filled.filled.sum())} of {filled.filled.size} marker samples filled by the model; "
              f"flags and stds in {filled_flags_path(args.filled)})")
    finish_track(args, model, result, data, truth, viewers)
    return 0


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    """track's live (--source, --publish), display (--viz, --replay) and figure (--plot) flags."""
    flag = parser.add_argument
    flag("--source", metavar="URL", help="live markers instead of --markers: udp://HOST:PORT (listen; one datagram per frame), "
         "lsl://name=NAME or lsl://type=TYPE (an LSL stream), qtm://HOST[:PORT] (Qualisys QTM real time), natnet://HOST[:PORT] "
         "(OptiTrack Motive, unicast); lsl, qtm and natnet need pip install 'artic-est[live]'")
    flag("--publish", metavar="URL", help="with --source: send each estimate to udp://HOST:PORT (a datagram) or as the LSL stream "
         "lsl://name=NAME (the angle CSV's columns as channels)")
    flag("--resolve-timeout", type=float, default=5.0, metavar="S", help="with --source lsl://: how long to look for the stream "
         "(default 5)")
    flag("--lsl-order", choices=("xml", "model"), default="xml", help="with --source lsl://: 'model' takes a stream without channel "
         "metadata as x, y, z per marker in the model's order (default: channels named in the stream's XML)")
    flag("--seconds", type=float, metavar="S", help="with --source: stop after S s (default: at Ctrl-C, SIGTERM or the idle timeout)")
    flag("--idle-timeout", type=float, default=10.0, metavar="S", help="with --source: stop when no datagram came for S s (default 10)")
    flag("--viz", action="store_true", help="draw live in MeshCat at <= 60 Hz in its own process (URL printed)")
    flag("--replay", action="store_true", help="after tracking, play the result in MeshCat at real speed")
    flag("--zmq-url", metavar="URL", help="with --viz / --replay: join this MeshCat server (tcp://HOST:PORT) instead of starting one")
    flag("--plot", metavar="FIG", help="figure (.png .pdf .svg): angles with ±2σ (and the truth when known), error, covariance norm")


def check_live_arguments(args: argparse.Namespace) -> None:
    """One-line errors for flag combinations track cannot honour, before any work."""
    from ..plots import check_figure_path

    if args.source and args.markers:
        raise ArticError("--source and --markers: give one, a live address or a recording")
    if args.source:
        from ..publish.live import PUBLISHERS
        from ..sources.live import SOURCES, scheme

        scheme(args.source, "--source", SOURCES)
        if args.publish:
            scheme(args.publish, "--publish", PUBLISHERS)
    if not args.resolve_timeout > 0:
        raise ArticError(f"--resolve-timeout: {args.resolve_timeout} is not a duration > 0 in s")
    if args.source and (args.smooth or args.output_hz):
        raise ArticError("--smooth and --output-hz work on recordings; live tracking (--source) writes one row per frame")
    if not args.source and (args.publish or args.seconds is not None):
        raise ArticError("--publish and --seconds need --source URL (a live source)")
    if args.seconds is not None and not args.seconds > 0:
        raise ArticError(f"--seconds: {args.seconds} is not a duration > 0 in s")
    if not args.idle_timeout > 0:
        raise ArticError(f"--idle-timeout: {args.idle_timeout} is not a duration > 0 in s")
    if args.plot:
        check_figure_path(args.plot)


class Viewers:
    """The MeshCat server and live display that track's --viz / --replay ask for (nothing without them).

    On exit the live display stops; the server stays up for finish_track's replay when --replay is given.
    """

    def __init__(self, args: argparse.Namespace, model: MarkerModel) -> None:
        self.args, self.model = args, model
        self.server: MeshcatServer | None = None
        self.view: LiveView | None = None
        self.on_estimate: Callable[..., None] | None = None

    def __enter__(self) -> Viewers:
        if self.args.viz or self.args.replay:
            from ..viz import LiveView, MeshcatServer

            with flag_names({"zmq_url": "--zmq-url"}):
                self.server = MeshcatServer(self.args.zmq_url)
            if self.args.viz:
                try:
                    self.view = LiveView(self.model, server=self.server)
                except BaseException:
                    self.close()
                    raise
                self.on_estimate = self.view.publish
                print(f"MeshCat (live): {self.server.web_url}", flush=True)
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self.view is not None:
            self.view.close()
        if exc_type is not None or not self.args.replay:
            self.close()

    def close(self) -> None:
        """End the MeshCat server if one was started."""
        if self.server is not None:
            self.server.close()


def run_track_live(args: argparse.Namespace, model: MarkerModel) -> int:
    """track --source URL: filter the live frames until SIGINT / SIGTERM / --seconds / idle, then write."""
    import threading

    from ..files.angles import write_angles
    from ..publish.live import open_publisher
    from ..sources.live import open_source
    from ..tracking.ekf import JerkEKF
    from ..tracking.recording import filter_source, make_filter

    stop = threading.Event()
    JerkEKF(model).warm_up()  # the compiled kernels loaded before the first frame
    consider = model.param_covariance is not None and bool(args.consider)
    ekf = make_filter(model, consider=consider, refine=bool(args.refine))
    unlabelled = args.unlabelled
    with StopOnSignals(stop), flag_names(SOURCE_FLAGS), open_source(
        args.source, model.marker_names, timeout=args.idle_timeout, seconds=args.seconds, stop=stop, unlabelled=unlabelled,
        resolve_timeout=args.resolve_timeout, lsl_order=args.lsl_order,
    ) as source:  # fmt: skip
        kind = args.source.partition("://")[0]
        with Viewers(args, model) as viewers:
            with flag_names({"url": "--publish"}):
                publisher = open_publisher(args.publish, model, rate=source.rate) if args.publish else None
            lsl_times = kind == "lsl" or not (args.publish or "").startswith("lsl://")  # else the sender's clock, moved to LSL's
            view = viewers.view

            def on_estimate(estimate, frame) -> None:
                nonlocal lsl_times
                if publisher is not None:
                    if not lsl_times:
                        from pylsl import local_clock

                        publisher.time_offset, lsl_times = local_clock() - estimate.time, True  # type: ignore[attr-defined]
                    publisher.send(estimate)
                if view is not None:
                    view.publish(estimate, frame, estimate.q_cov)

            frames = source
            labeller = None
            if unlabelled or args.relabel:
                from ..tracking.labelling import LabellingFilter, labelled_frames

                labeller = LabellingFilter(ekf, hint=args.relabel)
                frames = labelled_frames(labeller, source)
            labels = "unlabelled points" if unlabelled else f"{model.n_markers} markers ({', '.join(model.marker_names)})"
            print(f"{'listening on' if kind == 'udp' else 'connected to'} {source.url} for {labels}", flush=True)
            try:
                track, _ = filter_source(model, frames, on_estimate if publisher or view else None, ekf)
            finally:
                published = f"; published {publisher.sent} estimates to {args.publish}" if publisher else ""
                print(f"{kind}: {source.counts.summary()}{published}", flush=True)
                if labeller is not None:
                    print(labeller.counts.summary(), flush=True)
                if publisher is not None:
                    publisher.close()
    print_track_summary(model, track, None)
    write_angles(args.out, model, track, args.degrees)
    print(f"wrote {args.out}")
    finish_track(args, model, track, None, None, viewers)
    return 0


def finish_track(args: argparse.Namespace, model: MarkerModel, track, data, truth, viewers: Viewers) -> None:
    """After tracking: the figure (--plot) and the replay at real speed (--replay)."""
    if args.plot:
        from ..files.angles import angle_columns
        from ..plots import AnglesTable, plot_angles

        if truth is not None and tuple(truth.joints) != tuple(model.joint_names):
            print(f"warning: the truth's joints {list(truth.joints)} are not the model's; plotting without it", file=sys.stderr)
            truth = None
        table = AnglesTable.from_columns(angle_columns(model, track), degrees=False)
        plot_angles(args.plot, table, model, truth, title=f"{model.config.name}: joint estimates")
        print(f"wrote {args.plot}")
    if args.replay:
        import threading

        from ..viz import Scene, replay

        stop = threading.Event()
        try:
            scene = Scene(model, server=viewers.server)
            print(f"MeshCat (replay): {scene.url}", flush=True)
            with StopOnSignals(stop):
                frames = replay(scene, track, data, stop=stop)
            print(f"replayed {track.time[-1] - track.time[0]:.2f} s in {frames} frames")
        finally:
            viewers.close()
