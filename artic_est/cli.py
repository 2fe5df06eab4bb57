"""`artic-est`: motion-capture markers to joint angles. Sub-commands stay thin: they call the library.

Units: metres, radians, seconds everywhere (flags included) unless a flag says otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Callable, Sequence

import numpy as np

from .errors import ArticError
from .model import MarkerModel, plugin_config_path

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


def load_model(args: argparse.Namespace) -> MarkerModel:
    """The model the --config / --urdf / --plugin flags name."""
    if getattr(args, "config", None):
        return MarkerModel.from_yaml(args.config)
    if getattr(args, "urdf", None):
        return MarkerModel.from_urdf(args.urdf)
    return MarkerModel.from_yaml(plugin_config_path(args.plugin))


# check ------------------------------------------------------------------------------------------


def describe(model: MarkerModel) -> dict:
    """The model as plain data: nq, nv, joints, markers, parameters, base."""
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
    flag("--out", required=True, metavar="FILE", help="markers file (.c3d, .trc, .csv, .npz); truth in <stem>.truth.npz beside it")


@command("simulate", "simulated motion capture: write a markers file and its truth", _simulate_arguments)
def run_simulate(args: argparse.Namespace) -> int:
    import os

    from .sources.files import write_markers
    from .sources.sim import simulate, truth_path, write_truth

    model = load_model(args)
    names = ("seconds", "rate", "noise", "occlusion", "bursts", "burst_s", "outliers", "swaps", "speed", "seed")
    settings = {name: getattr(args, name) for name in names}
    data, truth = simulate(model, **settings)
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

EMBEDDED_DEMO = {"seconds": 10.0, "rate": 480.0, "noise": 0.003, "occlusion": 0.1, "seed": 0}


def _track_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    flag = parser.add_argument
    flag("--markers", metavar="FILE", help="recording (.c3d .trc .tsv .csv .npz); without it: a simulated recording "
         "(10 s, 480 Hz, 3 mm noise, 10 %% occlusion) tracked against its truth")
    flag("--out", default="angles.csv", metavar="FILE", help="angles .csv or .npz (default angles.csv)")
    flag("--smooth", action="store_true", help="write the RTS-smoothed estimates (offline)")
    flag("--degrees", action="store_true", help="angles and their stds in degrees (default rad)")
    flag("--output-hz", type=float, metavar="HZ", help="one row per 1/HZ s (default: one row per marker frame)")


def progress_bar(label: str) -> Callable[[int, int], None]:
    """A one-line progress display on stderr."""

    def show(done: int, total: int) -> None:
        if total >= 5000:
            end = "\n" if done >= total else ""
            print(f"\r{label} {done}/{total} frames ({100 * done / total:3.0f} %)", end=end, file=sys.stderr, flush=True)

    return show


def print_track_summary(model: MarkerModel, track, errors: np.ndarray | None) -> None:
    """Per tangent coordinate: RMSE and 2-sigma coverage against a truth (degrees or mm), and the speed."""
    used = track.used.sum(axis=1)
    gated = int(track.gated.sum())
    print(f"{len(track)} rows, {track.us_per_frame:.1f} µs per marker frame (filter), "
          f"{used.mean():.1f} of {model.n_markers} markers used on average, {gated} marker samples gated")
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


@command("track", "estimate joint angles from markers (the main job)", _track_arguments)
def run_track(args: argparse.Namespace) -> int:
    import os

    from .angles_io import write_angles
    from .sources.files import check_scale, read_markers
    from .sources.sim import read_truth, simulate, truth_path
    from .tracking import track_recording, tracking_errors

    model = load_model(args)
    truth = None
    if args.markers:
        data = read_markers(args.markers, names=model.marker_names)
        check_scale(data, model.size_m, args.markers)
        if os.path.isfile(truth_path(args.markers)):
            truth = read_truth(truth_path(args.markers))
    else:
        data, truth = simulate(model, **EMBEDDED_DEMO)
        print(f"simulated {len(data)} frames of {model.config.name} ({model.n_markers} markers): "
              f"{EMBEDDED_DEMO['noise'] * 1000:g} mm noise, {EMBEDDED_DEMO['occlusion']:.0%} occlusion")
    filtered, smoothed = track_recording(model, data, args.output_hz, args.smooth, progress_bar("tracking"))
    result = smoothed if smoothed is not None else filtered
    errors = None if truth is None else tracking_errors(model, result, truth.time, truth.q)
    print_track_summary(model, result, errors)
    write_angles(args.out, model, result, args.degrees)
    print(f"wrote {args.out}")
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
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command][2](args)
    except ArticError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
