"""The LSL outlet's layout (publish/lsl.py) without a stream: its channels are the angle CSV's, the URL and rate checked
before pylsl is loaded. The outlet on the wire is tested in tests/sources/test_lsl.py, the only module that loads pylsl."""

from __future__ import annotations

import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.publish.lsl import LslPublisher, _estimate_table, estimate_channel_names

from conftest import INDEX_FINGER


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_publisher_url_needs_a_name(finger: MarkerModel) -> None:
    with pytest.raises(MarkerDataError, match="write lsl://name=NAME"):
        LslPublisher("lsl://type=Angles", finger)


def test_a_negative_rate_is_refused_before_pylsl_is_needed(finger: MarkerModel) -> None:
    with pytest.raises(MarkerDataError, match=r"^rate: -1\.0 Hz is not >= 0"):
        LslPublisher("lsl://name=x", finger, rate=-1.0)


def test_the_channels_are_the_angle_csvs_with_their_units(model_path) -> None:
    model = MarkerModel.from_yaml(model_path)
    names, units, types, index = _estimate_table(model)
    assert names == estimate_channel_names(model) and len(units) == len(types) == len(names)
    unit = dict(zip(names, units))
    table = model.joint_table
    for n, joint in enumerate(table.names):
        assert unit[joint] == unit[f"{joint}_std"] == table.units[n]
    assert names[-2:] == ["nis", "markers_used"] and types[-2:] == ["NIS", "Count"]
    columns = sorted([*index["q_cols"], *index["angle_cols"], *index["std_cols"]])
    assert columns == list(range(len(names) - 2))  # every channel but the last two from q or q_std, once
    assert sorted(index["std"]) == list(range(model.nv))  # each tangent coordinate's std once
