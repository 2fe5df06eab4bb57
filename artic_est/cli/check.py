"""`artic-est check`: validate a model and print its joints, markers and parameters (a table, or JSON)."""

from __future__ import annotations

import argparse
import json

from .common import add_model_arguments, command, load_model


def _fmt(x: float | None, scale: float = 1.0, width: int = 8, digits: int = 1) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * scale:{width}.{digits}f}"


def print_description(info: dict) -> None:
    """A readable table of `describe`'s output: limits in degrees, offsets in mm."""
    from ..body.joints import DISPLAY

    p = print
    p(f"model {info['name']}: {info['urdf']}")
    p(f"base: link {info['base']['link']}, mode {info['base']['mode']}; nq {info['nq']}, nv {info['nv']}")
    p("")
    p(f"{'joint':<20} {'type':<11} {'lower':>8} {'upper':>8}  unit")
    for j in info["joints"]:
        scale, unit = DISPLAY[j["unit"]]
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
    from ..body.description import describe
    from ..calibration.identifiability import prior_decided_directions

    model = load_model(args)
    info = describe(model)
    info["prior_decided"] = [d.describe() for d in prior_decided_directions(model)]
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print_description(info)
    return 0
