"""`artic-est plot`: a figure of an angles file (with its truth when given) or of a calibrated YAML's parameters."""

from __future__ import annotations

import argparse
import os

from .common import add_model_arguments, command, flag_names, load_model


def _plot_arguments(parser: argparse.ArgumentParser) -> None:
    flag = parser.add_argument
    flag("input", metavar="FILE", help="angles .csv / .npz written by track, or a calibrated .yaml (parameter bars)")
    flag("--out", required=True, metavar="FIG", help="figure to write (.png .pdf .svg)")
    flag("--truth", metavar="FILE", help="<stem>.truth.npz of a simulated recording (needs --config, --urdf or --plugin)")
    flag("--title", default="", help="figure title")
    add_model_arguments(parser, required=False)


@command("plot", "figures: angles with ±2σ, error and covariance norm (angles file) or calibration bars (calibrated YAML)", _plot_arguments)
def run_plot(args: argparse.Namespace) -> int:
    from ..plots import check_figure_path, plot_angles, plot_calibration, read_angles
    from ..sources.sim import read_truth

    check_figure_path(args.out)
    if os.path.splitext(args.input)[1].lower() in (".yaml", ".yml"):
        size = plot_calibration(args.out, args.input, args.title)
    else:
        model = load_model(args) if (args.config or args.urdf or args.plugin) else None
        truth = read_truth(args.truth) if args.truth else None
        with flag_names({"truth": "--truth", "model": "the model (--config, --urdf or --plugin)"}):
            size = plot_angles(args.out, read_angles(args.input), model, truth, args.title)
    print(f"wrote {args.out} ({size[0]} x {size[1]} px)")
    return 0
