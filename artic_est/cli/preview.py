"""`artic-est preview`: a model in MeshCat, its joints swept through their limits."""

from __future__ import annotations

import argparse

from ..errors import ArticError
from .common import StopOnSignals, add_model_arguments, command, flag_names, load_model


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

    from ..viz import Scene, frame_names, preview

    if not args.sweep_s > 0 or args.seconds < 0:
        raise ArticError(f"--sweep-s {args.sweep_s} must be > 0 and --seconds {args.seconds} >= 0, in s")
    model = load_model(args)
    stop = threading.Event()
    with flag_names({"zmq_url": "--zmq-url"}), Scene(model, zmq_url=args.zmq_url, labels=True) as scene, StopOnSignals(stop):
        print(f"MeshCat: {scene.url}", flush=True)
        for kind, names in frame_names(model).items():
            print(f"{kind}: {', '.join(names)}")
        if args.wait:
            print("waiting for a browser to open the page (Ctrl-C to stop)", flush=True)
            scene.wait_for_browser(stop)
        frames = 0 if stop.is_set() else preview(scene, args.sweep_s, args.seconds, stop)
    print(f"swept {len(model.joint_names)} joints in {frames} frames")
    return 0
