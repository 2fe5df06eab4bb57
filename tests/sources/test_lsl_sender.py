"""The LSL MoCap sender (sources/lsl_sender.py) before any stream: its URL, unit and package checked in one line each.
Streams on the wire are tested in tests/sources/test_lsl.py, the only module that loads pylsl."""

from __future__ import annotations

import sys

import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.sources.lsl_sender import stream_lsl
from artic_est.sources.sim import simulate

from conftest import CHAIN


@pytest.fixture(scope="module")
def data():
    recording, _ = simulate(MarkerModel.from_yaml(CHAIN), seconds=0.1, rate=100)
    return recording


@pytest.mark.parametrize(
    ("url", "unit", "message"),
    [
        ("lsl://type=MoCap", "millimeters", r"^url: 'lsl://type=MoCap' names no stream; write lsl://name=NAME$"),
        ("udp://127.0.0.1:9", "millimeters", "^url: .*lsl://name=NAME"),
        ("lsl://name=x", "inches", "^stream_lsl: unit 'inches'"),
    ],
    ids=["a type", "not lsl", "unit"],
)
def test_what_is_refused_before_a_stream_opens(data, url: str, unit: str, message: str) -> None:
    with pytest.raises(MarkerDataError, match=message) as error:
        stream_lsl(url, data, unit=unit)
    assert "\n" not in str(error.value)


def test_a_missing_pylsl_is_a_one_line_error(data, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pylsl", None)  # import pylsl raises ImportError
    with pytest.raises(MarkerDataError, match=r"^url lsl://name=x: needs the pylsl package; pip install 'artic-est\[live\]'$"):
        stream_lsl("lsl://name=x", data)
