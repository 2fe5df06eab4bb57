"""`artic-est simulate`: simulated motion capture, written to a markers file with its truth or streamed live (--stream)."""

from __future__ import annotations

import argparse
import os

from ..errors import ArticError
from .common import StopOnSignals, add_model_arguments, command, flag_names, load_model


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
    from ..sources.files import write_markers
    from ..sources.sim import simulate, truth_path, write_truth

    model = load_model(args)
    names = ("seconds", "rate", "noise", "occlusion", "bursts", "burst_s", "outliers", "swaps", "speed", "seed")
    settings = {name: getattr(args, name) for name in names}
    with flag_names({name: "--" + name.replace("_", "-") for name in names}):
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

    from ..sources.live import SOURCES, scheme, serve_recording

    udp = scheme(args.stream, "--stream", SOURCES) == "udp"
    if not udp and (args.loss or args.garbage or args.format != "binary"):
        raise ArticError("--format, --loss and --garbage shape UDP datagrams; give --stream udp://HOST:PORT or leave them out")
    stop = threading.Event()
    print(f"streaming {len(data)} frames at {data.rate:g} Hz to {args.stream}" + (f" ({args.format})" if udp else ""), flush=True)
    options = {"fmt": args.format, "loss": args.loss, "garbage": args.garbage, "seed": args.seed} if udp else {}
    with StopOnSignals(stop), flag_names({"url": "--stream", "loss": "--loss", "garbage": "--garbage"}):
        said = serve_recording(args.stream, data, stop, lambda url: print(f"listening on {url}", flush=True), **options)
    print(said)
    return 0
