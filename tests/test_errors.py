"""The exceptions (errors.py): one base the CLI turns into one line and exit code 2; anything else is a bug, not caught."""

from __future__ import annotations

import inspect

import pytest

from artic_est import errors
from artic_est.cli import common, main

SUBCLASSES = (errors.ConfigError, errors.MarkerDataError, errors.CalibrationError, errors.TrackingError)


def test_every_exception_of_the_module_is_an_artic_error() -> None:
    defined = [value for _, value in inspect.getmembers(errors, inspect.isclass) if value.__module__ == errors.__name__]
    assert set(defined) == {errors.ArticError, *SUBCLASSES}
    for error in SUBCLASSES:
        assert issubclass(error, errors.ArticError) and error is not errors.ArticError
        assert not issubclass(error, (ValueError, TypeError))  # a caller's `except ValueError` never swallows one
    assert errors.ArticError.__bases__ == (Exception,)


def _failing(error: BaseException):
    def run(args) -> int:
        raise error

    return run


@pytest.mark.parametrize("error", SUBCLASSES, ids=lambda e: e.__name__)
def test_the_cli_turns_each_into_one_line_and_exit_2(monkeypatch, capsys, error) -> None:
    help_text, arguments, _ = common.COMMANDS["check"]
    monkeypatch.setitem(common.COMMANDS, "check", (help_text, arguments, _failing(error("model.yaml: joints[0]: 'x' is not a joint"))))
    assert main(["check", "--plugin", "index_finger"]) == 2
    assert capsys.readouterr().err == "error: model.yaml: joints[0]: 'x' is not a joint\n"


def test_the_cli_lets_any_other_exception_through(monkeypatch) -> None:
    help_text, arguments, _ = common.COMMANDS["check"]
    monkeypatch.setitem(common.COMMANDS, "check", (help_text, arguments, _failing(ValueError("a bug"))))
    with pytest.raises(ValueError, match="a bug"):
        main(["check", "--plugin", "index_finger"])
