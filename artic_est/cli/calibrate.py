"""`artic-est calibrate`: fit the model's parameters to a recording; write a calibrated YAML (and its figure)."""

from __future__ import annotations

import argparse
import sys

from .common import add_model_arguments, add_reading_arguments, command, flag_names, load_model, read_recording

DEFAULT_CALIBRATION_S = 60.0  # without --frames: the whole recording up to this long [s]


def _calibrate_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    flag = parser.add_argument
    flag("--markers", required=True, metavar="FILE",
         help="recording (.c3d .trc .tsv .csv .npz), positions in m unless the file says otherwise")
    add_reading_arguments(parser)
    flag("--frames", type=frame_count, default=None, metavar="N|all",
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


def frame_count(text: str) -> int | str:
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
    from ..calibration import calibrate
    from ..files.angles import check_output_path, write_calibrated_yaml

    model = load_model(args)
    check_output_path(args.out)
    if args.plot:
        from ..plots import check_figure_path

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
        with flag_names({"frames": "--frames"}):
            result = calibrate(model, data.markers, frames=frames, robust=args.robust, times=data.times,
                               robust_scale_m=args.robust_scale, progress=calibration_progress)
    finally:
        print(file=sys.stderr)
    print(result.summary())
    write_calibrated_yaml(args.out, result, model.config)
    print(f"wrote {args.out}")
    if args.plot:
        from ..plots import plot_calibration

        plot_calibration(args.plot, args.out)
        print(f"wrote {args.plot}")
    return 0
