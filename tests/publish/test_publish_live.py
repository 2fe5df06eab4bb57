"""Estimate publishers by URL (publish/live.py): udp:// and lsl:// each their own publisher, a bad URL lists them."""

from __future__ import annotations

import sys

import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.publish.live import PUBLISHERS, open_publisher
from artic_est.publish.udp import UdpPublisher

from conftest import CHAIN_FLOATING


@pytest.fixture(scope="module")
def model() -> MarkerModel:
    return MarkerModel.from_yaml(CHAIN_FLOATING)


def test_udp_opens_a_udp_publisher_sized_for_the_model(model: MarkerModel) -> None:
    publisher = open_publisher("udp://127.0.0.1:9", model)
    try:
        assert isinstance(publisher, UdpPublisher) and (publisher.nq, publisher.nv) == (model.nq, model.nv)
        assert publisher.sent == 0
    finally:
        publisher.close()


def test_lsl_opens_the_lsl_publisher(model: MarkerModel, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pylsl", None)  # no outlet here: the LSL publisher says it needs pylsl
    with pytest.raises(MarkerDataError, match=r"^url lsl://name=x: needs the pylsl package"):
        open_publisher("lsl://name=x", model)


@pytest.mark.parametrize("url", ["qtm://127.0.0.1", "out.csv", "tcp://127.0.0.1:9"])
def test_a_url_that_is_no_publisher_lists_the_valid_ones(model: MarkerModel, url: str) -> None:
    with pytest.raises(MarkerDataError) as error:
        open_publisher(url, model)
    assert str(error.value) == f"url: {url!r} is not a live address; write one of {', '.join(PUBLISHERS)}"
