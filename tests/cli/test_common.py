"""What the sub-commands share (cli/common.py): flag_names, the model flags, main's exit codes, StopOnSignals."""

from __future__ import annotations

import argparse
import os
import signal
import threading

import pytest

from artic_est.body.model import MarkerModel
from artic_est.cli import COMMANDS, StopOnSignals, Terminated, build_parser, main
from artic_est.cli.common import add_model_arguments, flag_names, load_model
from artic_est.errors import ArticError, ConfigError

from conftest import INDEX_FINGER, INDEX_FINGER_URDF, assert_close

FLAGS = {"out_dir": "--out-dir", "calibrate": "--calibrate"}


@pytest.mark.parametrize(
    ("said", "worded"),
    [
        ("out_dir /x: is a file", "--out-dir /x: is a file"),
        ("out_dir: give a folder", "--out-dir: give a folder"),
        ("frames need `calibrate`; give `calibrate` too", "frames need --calibrate; give --calibrate too"),
    ],
    ids=["leading", "leading-colon", "backquoted"],
)
def test_flag_names_rewords_a_library_argument_as_its_flag(said: str, worded: str) -> None:
    with pytest.raises(ConfigError) as caught, flag_names(FLAGS):
        raise ConfigError(said)
    assert type(caught.value) is ConfigError and str(caught.value) == worded
    assert caught.value.__suppress_context__  # one line: the library's wording not chained in


def test_flag_names_leaves_other_errors_as_they_are() -> None:
    unlisted = ArticError("jobs: '0' is not a process count; `seed` too")  # neither argument is in FLAGS
    with pytest.raises(ArticError) as caught, flag_names(FLAGS):
        raise unlisted
    assert caught.value is unlisted
    with pytest.raises(ValueError, match="out_dir"), flag_names(FLAGS):  # not an ArticError: not the user's to fix
        raise ValueError("out_dir: a bug")


def test_the_model_flags_are_one_of_config_urdf_plugin() -> None:
    parser = argparse.ArgumentParser(exit_on_error=False)
    add_model_arguments(parser)
    for flags, model in (
        (["--config", str(INDEX_FINGER)], MarkerModel.from_yaml(INDEX_FINGER)),
        (["--urdf", str(INDEX_FINGER_URDF)], MarkerModel.from_urdf(INDEX_FINGER_URDF)),
        (["--plugin", "index_finger"], MarkerModel.from_plugin("index_finger")),
    ):
        loaded = load_model(parser.parse_args(flags))
        assert loaded.marker_names == model.marker_names and loaded.joint_names == model.joint_names
        assert_close(loaded.p, model.p, atol=0.0)
    with pytest.raises(argparse.ArgumentError, match="not allowed with"):
        parser.parse_args(["--plugin", "index_finger", "--urdf", str(INDEX_FINGER_URDF)])
    optional = argparse.ArgumentParser()
    add_model_arguments(optional, required=False)
    assert optional.parse_args([]).plugin is None


def test_the_parser_lists_every_command_in_registration_order(capsys) -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == list(COMMANDS) == ["check", "simulate", "track", "preview", "plot", "calibrate", "export", "batch"]
    with pytest.raises(SystemExit) as exited:
        main(["track", "--plugin", "index_finger", "--no-such-flag"])
    assert exited.value.code == 2 and "--no-such-flag" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("raised", "code", "line"),
    [(ConfigError("--x: 3 is not a rate"), 2, "error: --x: 3 is not a rate"), (KeyboardInterrupt(), 130, "interrupted"),
     (Terminated(), 143, "terminated")],
    ids=["error", "sigint", "sigterm"],
)
def test_main_turns_errors_and_signals_into_one_line_and_an_exit_code(monkeypatch, capsys, raised, code: int, line: str) -> None:
    def run(args: argparse.Namespace) -> int:
        raise raised

    monkeypatch.setitem(COMMANDS, "check", (COMMANDS["check"][0], COMMANDS["check"][1], run))
    before = signal.getsignal(signal.SIGTERM)
    assert main(["check", "--plugin", "index_finger"]) == code
    assert capsys.readouterr().err.strip().splitlines() == [line]
    assert signal.getsignal(signal.SIGTERM) is before  # main's SIGTERM handler is gone again


def test_main_raises_terminated_on_sigterm_while_a_command_runs(monkeypatch, capsys) -> None:
    def run(args: argparse.Namespace) -> int:
        os.kill(os.getpid(), signal.SIGTERM)
        return 0  # not reached: SIGTERM raised Terminated in the main thread

    monkeypatch.setitem(COMMANDS, "check", (COMMANDS["check"][0], COMMANDS["check"][1], run))
    assert main(["check", "--plugin", "index_finger"]) == 143
    assert capsys.readouterr().err.strip() == "terminated"


def test_stop_on_signals_sets_the_event_instead_of_stopping_and_restores_the_handlers() -> None:
    stop = threading.Event()
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with StopOnSignals(stop):
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):  # the handler runs between bytecodes of the main thread
            if stop.is_set():
                break
        assert stop.is_set()
    assert {sig: signal.getsignal(sig) for sig in before} == before
