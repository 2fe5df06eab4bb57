"""`artic-est`: motion-capture markers to joint angles. Sub-commands stay thin: they call the library.

Units: metres, radians, seconds everywhere (flags included) unless a flag says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from .errors import ArticError

if TYPE_CHECKING:  # the heavy modules load in the commands that use them: --help stays fast
    import numpy as np

    from .model import MarkerModel
    from .viz import LiveView, MeshcatServer

Arguments = Callable[[argparse.ArgumentParser], None]
Runner = Callable[[argparse.Namespace], int]
COMMANDS: dict[str, tuple[str, Arguments, Runner]] = {}


def command(name: str, help: str, arguments: Arguments) -> Callable[[Runner], Runner]:
    """Register a sub-command: `arguments(parser)` adds its flags, the decorated `run(args)` returns the exit code."""

    def register(run: Runner) -> Runner:
        COMMANDS[name] = (help, arguments, run)
        return run

    return register


def add_model_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """--config FILE | --urdf FILE | --plugin NAME."""
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument("--config", metavar="FILE", help="model config YAML (a calibrated YAML too)")
    group.add_argument("--urdf", metavar="FILE", help="URDF whose marker_<name> links are the markers")
    group.add_argument("--plugin", metavar="NAME", help="a reference plugin, e.g. index_finger")


def add_reading_arguments(parser: argparse.ArgumentParser) -> None:
    """How a --markers file is read: --unlabelled / --relabel, --allow-truncated (track and calibrate)."""
    labels = parser.add_mutually_exclusive_group()
    labels.add_argument("--unlabelled", action="store_true", help="ignore the markers' labels: points in any order and count, "
                        "each frame labelled by the filter (minimum-cost assignment on the predicted markers)")
    labels.add_argument("--relabel", action="store_true", help="the labels are a hint: re-matched to the predicted markers each frame "
                        "(label swaps and mislabels corrected)")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="read a .trc / .tsv with fewer rows than its header announces (refused otherwise: a truncated export)")


def load_model(args: argparse.Namespace) -> MarkerModel:
    """The model the --config / --urdf / --plugin flags name."""
    from .model import MarkerModel, plugin_config_path

    if getattr(args, "config", None):
        return MarkerModel.from_yaml(args.config)
    if getattr(args, "urdf", None):
        return MarkerModel.from_urdf(args.urdf)
    return MarkerModel.from_yaml(plugin_config_path(args.plugin))


# check ------------------------------------------------------------------------------------------


def describe(model: MarkerModel) -> dict:
    """The model as plain data: nq, nv, joints, markers, parameters, base."""
    import numpy as np

    pm = model.pin_model
    joints = []
    for name in model.joint_names:
        joint = pm.joints[pm.getJointId(name)]
        kind = model.config.urdf_info.joints[name].type
        i = joint.idx_q
        bounded = joint.nq == 1 and np.isfinite(model.lower[i])
        joints.append(
            {
                "name": name,
                "type": kind,
                "idx_q": i,
                "idx_v": joint.idx_v,
                "lower": float(model.lower[i]) if bounded else None,
                "upper": float(model.upper[i]) if bounded else None,
                "unit": "m" if kind == "prismatic" else "rad",
            }
        )
    markers = [
        {"name": m.name, "link": m.link, "offset_m": list(m.offset), "std_m": m.std, "noise_std_m": float(s)}
        for m, s in zip(model.config.markers, model.marker_std)
    ]
    prm = model.params
    parameters = [
        {
            "name": n,
            "value": float(v),
            "lower": None if not np.isfinite(lo) else float(lo),
            "upper": None if not np.isfinite(hi) else float(hi),
            "std": float(s),
            "unit": u,
        }
        for n, v, lo, hi, s, u in zip(prm.names, prm.values, prm.lower, prm.upper, prm.std, prm.units)
    ]
    return {
        "name": model.config.name,
        "urdf": str(model.config.urdf),
        "base": {"link": model.config.base.link, "mode": model.config.base.mode},
        "nq": model.nq,
        "nv": model.nv,
        "joints": joints,
        "markers": markers,
        "parameters": parameters,
    }


def _fmt(x: float | None, scale: float = 1.0, width: int = 8, digits: int = 1) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * scale:{width}.{digits}f}"


def print_description(info: dict) -> None:
    """A readable table of `describe`'s output: limits in degrees, offsets in mm."""
    import numpy as np

    p = print
    p(f"model {info['name']}: {info['urdf']}")
    p(f"base: link {info['base']['link']}, mode {info['base']['mode']}; nq {info['nq']}, nv {info['nv']}")
    p("")
    p(f"{'joint':<20} {'type':<11} {'lower':>8} {'upper':>8}  unit")
    for j in info["joints"]:
        scale, unit = (1000.0, "mm") if j["unit"] == "m" else (180 / np.pi, "deg")
        p(f"{j['name']:<20} {j['type']:<11} {_fmt(j['lower'], scale)} {_fmt(j['upper'], scale)}  {unit}")
    p("")
    p(f"{'marker':<16} {'link':<18} {'x mm':>7} {'y mm':>7} {'z mm':>7} {'prior std mm':>13} {'noise mm':>9}")
    for m in info["markers"]:
        x, y, z = (1000 * v for v in m["offset_m"])
        p(f"{m['name']:<16} {m['link']:<18} {x:7.1f} {y:7.1f} {z:7.1f} {1000 * m['std_m']:13.1f} {1000 * m['noise_std_m']:9.1f}")
    p("")
    p(f"{'parameter':<22} {'value':>9} {'lower':>9} {'upper':>9} {'std':>8}  unit")
    for q in info["parameters"]:
        scale, unit = (1000.0, "mm") if q["unit"] == "m" else (1.0, "rad")
        held = "  (held)" if q["std"] == 0 else ""
        p(
            f"{q['name']:<22} {_fmt(q['value'], scale, 9, 2)} {_fmt(q['lower'], scale, 9, 2)} "
            f"{_fmt(q['upper'], scale, 9, 2)} {_fmt(q['std'], scale, 8, 2)}  {unit}{held}"
        )
    if "prior_decided" in info:
        p("")
        p("directions the markers cannot tell (the priors decide them):")
        for d in info["prior_decided"] or ["none"]:
            p(f"  {d}")


def _check_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the description as JSON")


@command("check", "validate a model and print its joints, markers and parameters", _check_arguments)
def run_check(args: argparse.Namespace) -> int:
    from .identifiability import prior_decided_directions

    model = load_model(args)
    info = describe(model)
    info["prior_decided"] = [d.describe() for d in prior_decided_directions(model)]
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print_description(info)
    return 0


# simulate ---------------------------------------------------------------------------------------


def _simulate_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    flag = parser.add_argument
    flag("--seconds", type=float, default=10.0, metavar="S", help="duration in s (default 10)")
    flag("--rate", type=float, default=480.0, metavar="HZ", help="frame rate in Hz (default 480)")
    flag("--noise", type=float, default=0.003, metavar="M", help="marker noise std per coordinate in m (default 0.003)")
    flag("--occlusion", type=float, default=0.0, metavar="RATIO", help="i.i.d. hidden-sample ratio in [0, 1) (default 0)")
    flag("--bursts", type=float, default=0.0, metavar="R", help="occlusion bursts per second, one marker or one link each (default 0)")
    flag("--burst-s", type=float, default=0.2, metavar="S", help="duration of a burst in s (default 0.2)")
    flag("--outliers", type=float, default=0.0, metavar="P", help="probability a visible sample is thrown 2-4 cm (default 0)")
    flag("--swaps", type=float, default=0.0, metavar="R", help="label swaps per second, 20-200 ms each (default 0)")
    flag("--speed", type=float, default=1.0, metavar="F", help="motion speed factor (default 1)")
    flag("--seed", type=int, default=0, metavar="N", help="random seed, a non-negative integer (default 0)")
    out = parser.add_mutually_exclusive_group(required=True)
    out.add_argument("--out", metavar="FILE", help="markers file (.c3d, .trc, .csv, .npz); truth in <stem>.truth.npz beside it")
    add_stream_arguments(parser, out)


@command("simulate", "simulated motion capture: write a markers file and its truth", _simulate_arguments)
def run_simulate(args: argparse.Namespace) -> int:
    from .sources.files import write_markers
    from .sources.sim import simulate, truth_path, write_truth

    model = load_model(args)
    names = ("seconds", "rate", "noise", "occlusion", "bursts", "burst_s", "outliers", "swaps", "speed", "seed")
    settings = {name: getattr(args, name) for name in names}
    data, truth = simulate(model, **settings)
    if args.stream:
        return run_stream(args, data)
    truth_file = truth_path(args.out)
    write_markers(args.out, data)
    try:
        write_truth(truth_file, truth)
    except BaseException:
        os.remove(args.out)  # no markers without their truth
        raise
    print(
        f"simulated {len(data)} frames x {model.n_markers} markers at {data.rate:g} Hz: "
        f"{100 * truth.occlusion_ratio:.1f} % hidden, {truth.n_bursts} bursts, {truth.n_outliers} outliers, "
        f"{truth.n_swaps} swaps -> {args.out}, {truth_file}"
    )
    return 0


# track ------------------------------------------------------------------------------------------

EMBEDDED_DEMO: dict[str, Any] = {"seconds": 10.0, "rate": 480.0, "noise": 0.003, "occlusion": 0.1, "seed": 0}
TUNE_SECONDS = 20.0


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
    flag("--output-hz", type=float, metavar="HZ", help="one row per 1/HZ s (default: one row per marker frame)")
    flag("--no-tune", action="store_true", help="keep the config's jerk_psd (default: scale it to the recording by "
         "maximum likelihood over its first 20 s)")
    flag("--refine", action="store_true",
         help="also refine the model's parameters from the markers (the calibration's covariance as their prior; on a file: "
         "from its first 20 s, then tracked with them; experimental, see the README)")
    flag("--consider", action="store_true", help="carry a calibrated YAML's parameter covariance into the filter, so the "
         "stds include what the calibration left uncertain (Schmidt-Kalman; about 10x the plain filter's cost)")
    add_live_arguments(parser)


def progress_bar(label: str) -> Callable[[int, int], None]:
    """A one-line progress display on stderr."""

    def show(done: int, total: int) -> None:
        if total >= 5000 and sys.stderr.isatty():
            end = "\n" if done >= total else ""
            print(f"\r{label} {done}/{total} frames ({100 * done / total:3.0f} %)", end=end, file=sys.stderr, flush=True)

    return show


def print_track_summary(model: MarkerModel, track, errors: np.ndarray | None) -> None:
    """Per tangent coordinate: RMSE and 2-sigma coverage against a truth (degrees or mm), and the speed."""
    import numpy as np

    used = track.used.sum(axis=1)
    gated = int(track.gated.sum())
    print(f"{len(track)} rows, {track.us_per_frame:.1f} µs per marker frame (filter), "
          f"{used.mean():.1f} of {model.n_markers} markers used on average, {gated} marker samples gated")
    if gated > 0.2 * max(int(track.used.sum()) + gated, 1):
        print(f"warning: {gated} of {int(track.used.sum()) + gated} visible marker samples were gated: the model does not fit "
              "this recording well; calibrate it first (artic-est calibrate ... --out calib.yaml, then --config calib.yaml)",
              file=sys.stderr)
    if errors is None:
        return
    settled = slice(min(len(track) // 10, 480), None)  # skip the first second of convergence
    print(f"{'coordinate':<16} {'RMSE':>8} {'unit':<4} {'2σ coverage':>12}")
    for k, name in enumerate(model.tangent_names):
        kind = model.config.urdf_info.joints[name].type if name in model.joint_names else name
        linear = kind == "prismatic" or name in ("base_x", "base_y", "base_z")
        scale, unit = (1000.0, "mm") if linear else (np.degrees(1.0), "deg")
        e = errors[settled, k]
        rmse = np.sqrt(np.mean(e**2)) * scale
        coverage = np.mean(np.abs(e) <= 2 * track.q_std[settled, k])
        print(f"{name:<16} {rmse:8.2f} {unit:<4} {coverage:12.3f}")


def labelled(model: MarkerModel, data, hint: bool):
    """--unlabelled / --relabel: the recording's points labelled by a filter pass (what it did printed).

    The pass runs twice: the first with the config's motion model, the second with it tuned to the
    first's labels (a motion model too slow for the recording gates markers the labelling needs).
    """
    from .assignment import label_recording
    from .tracking import tune_jerk_psd

    first, _ = label_recording(model, data, hint=hint)
    tuned, _ = tune_jerk_psd(model, first.head(TUNE_SECONDS))
    data, counts = label_recording(tuned, data, hint=hint)
    print(counts.summary())
    return data


def read_recording(args: argparse.Namespace, model: MarkerModel):
    """The --markers file in model order: read, checked (something seen, a plausible scale), labelled when asked."""
    from .sources.files import check_scale, check_visible, read_markers

    unlabelled = getattr(args, "unlabelled", False)
    data = read_markers(args.markers, names=None if unlabelled else model.marker_names, allow_truncated=args.allow_truncated)
    check_visible(data, args.markers)
    check_scale(data, model.size_m, args.markers)
    return labelled(model, data, args.relabel) if unlabelled or args.relabel else data


@command("track", "estimate joint angles from markers (the main job)", _track_arguments)
def run_track(args: argparse.Namespace) -> int:
    from .io import check_angles_path, write_angles
    from .sources.sim import read_truth, simulate, truth_path
    from .tracking import check_output_rate, track_recording, tracking_errors, tune_jerk_psd

    check_angles_path(args.out)  # outputs and rates refused before any work
    per_frame = ([f"--out {args.out}"] if args.out.lower().endswith(".c3d") else []) + ([f"--filled {args.filled}"] if args.filled else [])
    if args.filled:
        from .marker_results import check_filled_path

        check_filled_path(args.filled, keep=(args.out, args.markers))
    if args.source and per_frame:
        raise ArticError(f"{per_frame[0]}: holds the recording's markers; track a recording (--markers), not a live --source")
    if args.plot:
        from .plots import check_figure_path

        check_figure_path(args.plot)
    if args.output_hz is not None and not args.output_hz > 0:
        raise ArticError(f"--output-hz: {args.output_hz} is not a positive rate in Hz; give e.g. 1000")
    model = load_model(args)
    check_live_arguments(args)
    if args.source:
        return run_track_live(args, model)
    truth = None
    if args.markers:
        data = read_recording(args, model)
        if args.output_hz is not None:
            check_output_rate(model, float(data.times[-1] - data.times[0]), args.output_hz)  # before any work
        if os.path.isfile(truth_path(args.markers)):
            truth = read_truth(truth_path(args.markers))
    else:
        data, truth = simulate(model, **EMBEDDED_DEMO)
        print(f"simulated {len(data)} frames of {model.config.name} ({model.n_markers} markers): "
              f"{EMBEDDED_DEMO['noise'] * 1000:g} mm noise, {EMBEDDED_DEMO['occlusion']:.0%} occlusion")
    if not args.markers and (args.unlabelled or args.relabel):
        data = labelled(model, data, args.relabel)
    if per_frame:
        from .marker_results import check_frame_grid

        for what in per_frame:
            check_frame_grid(model, data.times, args.output_hz, what)  # one row per marker frame: before any work
    if not args.no_tune:
        model, scale = tune_jerk_psd(model, data.head(TUNE_SECONDS))
        print(f"jerk_psd x {scale:.3g}: the motion model scaled to this recording by maximum likelihood (--no-tune: as configured)")
    with Viewers(args, model) as viewers:
        filtered, smoothed = track_recording(model, data, args.output_hz, args.smooth, progress_bar("tracking"), viewers.on_estimate,
                                             refine=args.refine, consider=args.consider and model.param_covariance is not None)
    result = smoothed if smoothed is not None else filtered
    errors = None if truth is None else tracking_errors(model, result, truth.time, truth.q)
    print_track_summary(model, result, errors)
    write_angles(args.out, model, result, args.degrees, data=data)
    print(f"wrote {args.out}")
    if args.filled:
        from .marker_results import fill_markers, filled_flags_path, write_filled

        filled = fill_markers(model, result, data)
        write_filled(args.filled, filled)
        print(f"wrote {args.filled} ({int(filled.filled.sum())} of {filled.filled.size} marker samples filled by the model; "
              f"flags and stds in {filled_flags_path(args.filled)})")
    finish_track(args, model, result, data, truth, viewers)
    return 0


# live, visualization and plots ------------------------------------------------------------------


class StopOnSignals:
    """Inside the block, SIGINT and SIGTERM set `stop` (a clean end: outputs complete) instead of killing."""

    def __init__(self, stop) -> None:
        self.stop = stop
        self.previous: dict = {}

    def __enter__(self) -> StopOnSignals:
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            self.previous[sig] = signal.signal(sig, lambda *_: self.stop.set())
        return self

    def __exit__(self, *exc) -> None:
        import signal

        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


def add_stream_arguments(parser: argparse.ArgumentParser, out: argparse._MutuallyExclusiveGroup) -> None:
    """simulate --stream URL (instead of --out) and its test injections."""
    out.add_argument("--stream", metavar="URL", help="send the frames live, paced in real time, instead of --out: to a receiver at "
                     "udp://HOST:PORT, as an LSL outlet lsl://name=NAME, or as a simulated QTM (qtm://HOST[:PORT]) or Motive "
                     "(natnet://HOST[:PORT]) that track --source connects to")
    flag = parser.add_argument
    flag("--format", choices=("binary", "json", "json-names"), default="binary", help="with --stream: datagram form (default binary)")
    flag("--loss", type=float, default=0.0, metavar="P", help="with --stream: probability a frame is not sent (for tests; default 0)")
    flag("--garbage", type=float, default=0.0, metavar="P",
         help="with --stream: probability a malformed datagram follows a frame (for tests)")


def run_stream(args: argparse.Namespace, data) -> int:
    """Send a simulated recording live in real time (udp, lsl, qtm, natnet) until it ends or SIGINT / SIGTERM."""
    import threading

    from .sources.live import SOURCES, scheme, serve_recording

    udp = scheme(args.stream, "--stream", SOURCES) == "udp"
    if not udp and (args.loss or args.garbage or args.format != "binary"):
        raise ArticError("--format, --loss and --garbage shape UDP datagrams; give --stream udp://HOST:PORT or leave them out")
    stop = threading.Event()
    print(f"streaming {len(data)} frames at {data.rate:g} Hz to {args.stream}" + (f" ({args.format})" if udp else ""), flush=True)
    options = {"fmt": args.format, "loss": args.loss, "garbage": args.garbage, "seed": args.seed} if udp else {}
    with StopOnSignals(stop):
        said = serve_recording(args.stream, data, stop, lambda url: print(f"listening on {url}", flush=True), **options)
    print(said)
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
    from .plots import check_figure_path

    if args.source and args.markers:
        raise ArticError("--source and --markers: give one, a live address or a recording")
    if args.source:
        from .sources.live import PUBLISHERS, SOURCES, scheme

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
            from .viz import LiveView, MeshcatServer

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

    from .ekf import JerkEKF
    from .io import write_angles
    from .sources.live import open_publisher, open_source
    from .tracking import filter_source, make_filter

    stop = threading.Event()
    JerkEKF(model).warm_up()  # the compiled kernels loaded before the first frame
    consider = model.param_covariance is not None and args.consider
    ekf = make_filter(model, consider=consider, refine=args.refine)
    nv = model.nv
    unlabelled = args.unlabelled
    with StopOnSignals(stop), open_source(
        args.source, model.marker_names, timeout=args.idle_timeout, seconds=args.seconds, stop=stop, unlabelled=unlabelled,
        resolve_timeout=args.resolve_timeout, lsl_order=args.lsl_order,
    ) as source:  # fmt: skip
        kind = args.source.partition("://")[0]
        with Viewers(args, model) as viewers:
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
                    view.publish(estimate, frame, ekf.cov[:nv, :nv])

            frames = source
            labeller = None
            if unlabelled or args.relabel:
                from .assignment import LabellingFilter, labelled_frames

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
        from .io import angle_columns
        from .plots import AnglesTable, plot_angles

        if truth is not None and tuple(truth.joints) != tuple(model.joint_names):
            print(f"warning: the truth's joints {list(truth.joints)} are not the model's; plotting without it", file=sys.stderr)
            truth = None
        table = AnglesTable.from_columns(angle_columns(model, track), degrees=False)
        plot_angles(args.plot, table, model, truth, title=f"{model.config.name}: joint estimates")
        print(f"wrote {args.plot}")
    if args.replay:
        import threading

        from .viz import Scene, replay

        stop = threading.Event()
        try:
            scene = Scene(model, server=viewers.server)
            print(f"MeshCat (replay): {scene.url}", flush=True)
            with StopOnSignals(stop):
                frames = replay(scene, track, data, stop=stop)
            print(f"replayed {track.time[-1] - track.time[0]:.2f} s in {frames} frames")
        finally:
            viewers.close()


def _preview_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    flag = parser.add_argument
    flag("--zmq-url", metavar="URL", help="join this MeshCat server (tcp://HOST:PORT) instead of starting one")
    flag("--sweep-s", type=float, default=2.0, metavar="S", help="duration of each joint's sweep in s (default 2)")
    flag("--seconds", type=float, default=0.0, metavar="S", help="hold the zero pose S s after the sweep (default 0)")
    flag("--wait", action="store_true", help="wait until a browser opens the page before sweeping")


@command("preview", "show a model in MeshCat: zero pose, markers, frame names, then each joint swept through its limits",
         _preview_arguments)
def run_preview(args: argparse.Namespace) -> int:
    import threading

    from .viz import Scene, frame_names, preview

    if not args.sweep_s > 0 or args.seconds < 0:
        raise ArticError(f"--sweep-s {args.sweep_s} must be > 0 and --seconds {args.seconds} >= 0, in s")
    model = load_model(args)
    stop = threading.Event()
    with Scene(model, zmq_url=args.zmq_url, labels=True) as scene, StopOnSignals(stop):
        print(f"MeshCat: {scene.url}", flush=True)
        for kind, names in frame_names(model).items():
            print(f"{kind}: {', '.join(names)}")
        if args.wait:
            print("waiting for a browser to open the page (Ctrl-C to stop)", flush=True)
            scene.wait_for_browser(stop)
        frames = 0 if stop.is_set() else preview(scene, args.sweep_s, args.seconds, stop)
    print(f"swept {len(model.joint_names)} joints in {frames} frames")
    return 0


def _plot_arguments(parser: argparse.ArgumentParser) -> None:
    flag = parser.add_argument
    flag("input", metavar="FILE", help="angles .csv / .npz written by track, or a calibrated .yaml (parameter bars)")
    flag("--out", required=True, metavar="FIG", help="figure to write (.png .pdf .svg)")
    flag("--truth", metavar="FILE", help="<stem>.truth.npz of a simulated recording (needs --config, --urdf or --plugin)")
    flag("--title", default="", help="figure title")
    add_model_arguments(parser, required=False)


@command("plot", "figures: angles with ±2σ, error and covariance norm (angles file) or calibration bars (calibrated YAML)", _plot_arguments)
def run_plot(args: argparse.Namespace) -> int:
    from .plots import check_figure_path, plot_angles, plot_calibration, read_angles
    from .sources.sim import read_truth

    check_figure_path(args.out)
    if os.path.splitext(args.input)[1].lower() in (".yaml", ".yml"):
        size = plot_calibration(args.out, args.input, args.title)
    else:
        model = load_model(args) if (args.config or args.urdf or args.plugin) else None
        truth = read_truth(args.truth) if args.truth else None
        size = plot_angles(args.out, read_angles(args.input), model, truth, args.title)
    print(f"wrote {args.out} ({size[0]} x {size[1]} px)")
    return 0


# calibrate --------------------------------------------------------------------------------------


def _calibrate_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    flag = parser.add_argument
    flag("--markers", required=True, metavar="FILE",
         help="recording (.c3d .trc .tsv .csv .npz), positions in m unless the file says otherwise")
    add_reading_arguments(parser)
    flag("--frames", type=_frame_count, default=None, metavar="N|all",
         help="'all' (the default): the whole recording, the parameters that maximise the tracking filter's likelihood of "
         "every frame (consistent; about 1.3 s per second of 480 Hz finger data, 8 s for the 26-DOF hand; "
         f"by default the first {DEFAULT_CALIBRATION_S:g} s of a longer recording); "
         "or N frames chosen to span the motion, solved jointly with their poses (the paper: 20)")
    flag("--robust", nargs="?", const="huber", choices=["huber", "soft_l1", "cauchy"], default=None,
         help="robust loss on each marker's residual against outliers: huber (the default when given), soft_l1 or cauchy")
    flag("--robust-scale", type=float, default=None, metavar="M",
         help="marker residual in m beyond which --robust down-weights (default 3 x the marker noise std)")
    flag("--out", required=True, metavar="FILE", help="calibrated model YAML to write (load it with --config)")
    flag("--plot", metavar="FIG", help="figure (.png .pdf .svg) of the calibrated parameters with their stds")


DEFAULT_CALIBRATION_S = 60.0  # without --frames: the whole recording up to this long [s]


def _frame_count(text: str) -> int | str:
    """--frames: a positive count or 'all'."""
    if text == "all":
        return text
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a frame count; give a number such as 200, or all") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} is not a frame count; give 1 or more, or all")
    return n


def calibration_progress(stage: str, done: int, total: int) -> None:
    """The calibration's progress on one stderr line."""
    print(f"\r{stage:<16} {done:4d}/{total}", end="", file=sys.stderr, flush=True)


@command("calibrate", "fit base pose, segment lengths and marker offsets to a recording; write a calibrated YAML", _calibrate_arguments)
def run_calibrate(args: argparse.Namespace) -> int:
    from .calibration import calibrate
    from .io import check_output_path, write_calibrated_yaml

    model = load_model(args)
    check_output_path(args.out)
    if args.plot:
        from .plots import check_figure_path

        check_figure_path(args.plot)
    data = read_recording(args, model)
    try:
        frames = args.frames
        if frames is None:
            frames = "all"
            if data.times[-1] - data.times[0] > DEFAULT_CALIBRATION_S:
                print(f"calibrating from the first {DEFAULT_CALIBRATION_S:g} s of {data.times[-1] - data.times[0]:.0f} s "
                      "(--frames all for every frame)", file=sys.stderr)
                data = data.head(DEFAULT_CALIBRATION_S)
        elif isinstance(frames, int) and frames > len(data):
            print(f"warning: --frames {frames} is more than the recording's {len(data)} frames; using all of them", file=sys.stderr)
            frames = "all"
        result = calibrate(model, data.markers, frames=frames, robust=args.robust, times=data.times,
                           robust_scale_m=args.robust_scale, progress=calibration_progress)
    finally:
        print(file=sys.stderr)
    print(result.summary())
    write_calibrated_yaml(args.out, result, model.config)
    print(f"wrote {args.out}")
    if args.plot:
        from .plots import plot_calibration

        plot_calibration(args.plot, args.out)
        print(f"wrote {args.plot}")
    return 0


# export -----------------------------------------------------------------------------------------


def _export_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    parser.add_argument("--osim", required=True, metavar="FILE", help="OpenSim model to write (.osim): a body per moving link, "
                        "joints and coordinates named as ours (a .mot from track drives it), the markers; calibrated values included")
    parser.add_argument("--clamped", action="store_true", help="clamp the coordinates to the joint limits (default: ranges set, "
                        "not clamped: OpenSim's IK is then exact, see the README)")


@command("export", "write the model as an OpenSim model (.osim) for OpenSim's tools and our .mot files", _export_arguments)
def run_export(args: argparse.Namespace) -> int:
    from .osim_export import check_osim_path, write_osim

    check_osim_path(args.osim)  # refused before any work
    names = write_osim(load_model(args), args.osim, clamped=args.clamped)
    print(f"wrote {args.osim} ({names.summary()})")
    return 0


# batch ------------------------------------------------------------------------------------------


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
    flag("--frames", type=_frame_count, default=None, metavar="N|all",
         help="calibration frames, as calibrate's (default: all of the first 60 s)")
    flag("--robust", nargs="?", const="huber", choices=["huber", "soft_l1", "cauchy"], default=None,
         help="the calibration's robust loss, as calibrate's")
    flag("--smooth", action="store_true", help="write the RTS-smoothed estimates")
    flag("--degrees", action="store_true", help="angles and their stds in degrees (default rad)")
    flag("--output-hz", type=float, metavar="HZ", help="one row per 1/HZ s (default: one row per marker frame)")
    flag("--no-tune", action="store_true", help="keep the config's jerk_psd (default: tuned to each recording, as track)")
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
    from .batch import Options, parse_jobs, run_batch
    from .batch_report import UP_TO_DATE, ProgressBar
    from .kernels import compiled
    from .manifest import glob_trials, read_manifest
    from .model import plugin_config_path

    jobs = parse_jobs(args.jobs)
    if args.output_hz is not None and not args.output_hz > 0:
        raise ArticError(f"--output-hz: {args.output_hz} is not a positive rate in Hz; give e.g. 1000")
    model = args.config or args.urdf or (str(plugin_config_path(args.plugin)) if args.plugin else None)
    if args.manifest:
        trials = read_manifest(args.manifest, model)
    elif model is None:
        raise ArticError("--markers: give the model too, --config, --urdf or --plugin")
    else:
        trials = glob_trials(args.markers, model)
    options = Options(calibrate=args.calibrate, calibrate_on=args.calibrate_on, frames=args.frames, robust=args.robust,
                      smooth=args.smooth, degrees=args.degrees, output_hz=args.output_hz, tune=not args.no_tune, ext=f".{args.format}",
                      allow_truncated=args.allow_truncated, tune_seconds=TUNE_SECONDS, calibration_seconds=DEFAULT_CALIBRATION_S,
                      plots=args.plots and f".{args.plots}")
    if not compiled():
        print("compiling the filter's kernels with numba (first run only, about 20 s)", file=sys.stderr, flush=True)
    with ProgressBar(len(trials)) as bar:  # on stderr when it is a terminal; the lines on stdout
        results = run_batch(trials, args.out_dir, options, jobs, args.backend, args.scheduler, bar.line, bar.trial, force=args.force)
    failed = sum(not r.ok for r in results)
    summary = os.path.join(args.out_dir, "summary.csv")
    if failed:
        print(f"error: {failed} of {len(results)} trials failed (their rows in {summary} say why)", file=sys.stderr)
        return 1
    kept = sum(r.status == UP_TO_DATE for r in results)
    print(f"{len(results)} trials ok{f' ({kept} up to date)' if kept else ''} -> {summary}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every sub-command."""
    parser = argparse.ArgumentParser(prog="artic-est", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_text, arguments, _) in COMMANDS.items():
        arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: run a sub-command; an ArticError becomes one line on stderr and exit code 2."""
    if "numpy" not in sys.modules:
        # Every matrix here is small (at most a few hundred rows): BLAS threads only add overhead
        # (3x in calibration, 11x in the smoother on the hand). Set the variable yourself to override.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = build_parser().parse_args(argv)
    from .kernels import compiled

    if args.command in ("track", "calibrate", "simulate") and not compiled():
        print("compiling the filter's kernels with numba (first run only, about 20 s)", file=sys.stderr, flush=True)
    previous = _terminate_by_exception()
    try:
        return COMMANDS[args.command][2](args)
    except ArticError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("terminated", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


class Terminated(BaseException):
    """SIGTERM, raised wherever the command is (as SIGINT raises KeyboardInterrupt): outputs are left out, never partial."""


def _terminate_by_exception():
    """Make SIGTERM raise Terminated (from the main thread only); returns the handler it replaced, or None."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def terminate(signum, frame) -> None:
        raise Terminated

    return signal.signal(signal.SIGTERM, terminate)


if __name__ == "__main__":
    sys.exit(main())
