"""What the sub-commands share: their registration, the model and reading flags, the recording read, signals, and `main`.

A command module registers itself with `@command(...)`: the package imports them in the order of `--help`'s listing.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING

from ..errors import ArticError

if TYPE_CHECKING:  # the heavy modules load in the commands that use them: --help stays fast
    from pathlib import Path

    from ..body.model import MarkerModel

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


@contextlib.contextmanager
def flag_names(flags: Mapping[str, str]) -> Iterator[None]:
    """Inside, a library error that names an argument in `flags` is re-raised naming its flag instead (same type, one line).

    The library names an argument at the start of its message ("out_dir /x: ...", "jobs: ...") or
    in backquotes anywhere, alone or with a value ("give `calibrate` too", "give `swaps=0`"):
    {"out_dir": "--out-dir", "calibrate": "--calibrate", "swaps": "--swaps"} makes them
    "--out-dir /x: ...", "give --calibrate too" and "give --swaps 0".
    """
    try:
        yield
    except ArticError as error:
        text = str(error)
        worded = re.sub(r"`(\w+)(?:=(\w+))?`|^(\w+)(?=[: ])", lambda m: _flag(m, flags), text)
        if worded == text:
            raise
        raise type(error)(worded) from None


def _flag(match: re.Match[str], flags: Mapping[str, str]) -> str:
    """flag_names' replacement of one argument `name`, `name=value` or leading name: its flag (and value), or as it was."""
    name, value, leading = match.groups()
    flag = flags.get(name or leading)
    if flag is None:
        return match.group(0)
    return f"{flag} {value}" if value else flag


def load_model(args: argparse.Namespace) -> MarkerModel:
    """The model the --config / --urdf / --plugin flags name."""
    from ..body.model import MarkerModel

    if getattr(args, "config", None):
        return MarkerModel.from_yaml(args.config)
    if getattr(args, "urdf", None):
        return MarkerModel.from_urdf(args.urdf)
    return MarkerModel.from_yaml(plugin_path(args.plugin))


def plugin_path(name: str) -> Path:
    """The config YAML of the reference plugin --plugin names (an unknown name: an error naming --plugin)."""
    from ..body.plugins import plugin_config_path

    with flag_names({"name": "--plugin"}):
        return plugin_config_path(name)


TUNE_SECONDS = 20.0  # of a recording, what the motion model is tuned on (track, batch, --unlabelled) [s]


def progress_bar(label: str) -> Callable[[int, int], None]:
    """A one-line progress display on stderr."""

    def show(done: int, total: int) -> None:
        if total >= 5000 and sys.stderr.isatty():
            end = "\n" if done >= total else ""
            print(f"\r{label} {done}/{total} frames ({100 * done / total:3.0f} %)", end=end, file=sys.stderr, flush=True)

    return show


def labelled(model: MarkerModel, data, hint: bool):
    """--unlabelled / --relabel: the recording's points labelled by a filter pass (what it did printed).

    The pass runs twice: the first with the config's motion model, the second with it tuned to the
    first's labels (a motion model too slow for the recording gates markers the labelling needs).
    """
    from ..tracking.labelling import label_recording
    from ..tracking.recording import tune_jerk_psd

    first, _ = label_recording(model, data, hint=hint)
    tuned, _ = tune_jerk_psd(model, first.head(TUNE_SECONDS))
    data, counts = label_recording(tuned, data, hint=hint)
    print(counts.summary())
    return data


def read_recording(args: argparse.Namespace, model: MarkerModel):
    """The --markers file in model order: read, checked (something seen, a plausible scale), labelled when asked."""
    from ..sources.files import check_scale, check_visible, read_markers

    unlabelled = getattr(args, "unlabelled", False)
    with flag_names({"allow_truncated": "--allow-truncated"}):
        data = read_markers(args.markers, names=None if unlabelled else model.marker_names, allow_truncated=args.allow_truncated)
    check_visible(data, args.markers)
    check_scale(data, model.size_m, args.markers)
    return labelled(model, data, args.relabel) if unlabelled or args.relabel else data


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


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every sub-command."""
    from .. import cli  # the package: its docstring is the --help text

    parser = argparse.ArgumentParser(prog="artic-est", description=cli.__doc__)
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
    from ..kernels import compiled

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
