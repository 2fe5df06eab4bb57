"""`artic-est export`: the model as an OpenSim model (.osim)."""

from __future__ import annotations

import argparse

from .common import add_model_arguments, command, load_model


def _export_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    parser.add_argument("--osim", required=True, metavar="FILE", help="OpenSim model to write (.osim): a body per moving link, "
                        "joints and coordinates named as ours (a .mot from track drives it), the markers; calibrated values included")
    parser.add_argument("--clamped", action="store_true", help="clamp the coordinates to the joint limits (default: ranges set, "
                        "not clamped: OpenSim's IK is then exact, see the README)")


@command("export", "write the model as an OpenSim model (.osim) for OpenSim's tools and our .mot files", _export_arguments)
def run_export(args: argparse.Namespace) -> int:
    from ..files.osim_export import check_osim_path, write_osim

    check_osim_path(args.osim)  # refused before any work
    names = write_osim(load_model(args), args.osim, clamped=args.clamped)
    print(f"wrote {args.osim} ({names.summary()})")
    return 0
