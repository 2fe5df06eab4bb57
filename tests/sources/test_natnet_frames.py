"""One frame of the simulated Motive (sources/natnet_frames.py): the marker set, the labelled-marker list, the points."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.errors import MarkerDataError
from artic_est.sources.natnet_frames import ASSET_ID, OCCLUDED, UNLABELLED, VISIBLE, check_fits, checked_unlabelled, frame_entries

from conftest import assert_close

MARKERS = np.array([[0.1, 0.2, 0.3], [np.nan, np.nan, np.nan], [0.4, 0.5, 0.6]])
STRAYS = np.array([[1.0, 1.0, 1.0], [np.nan, 0.0, 0.0]])


def test_labelled_markers_are_the_asset_members_in_order_an_occluded_one_at_zero() -> None:
    sets, entries, points = frame_entries(MARKERS, STRAYS, "Hand", labelled=True, marker_sets=True, order_rng=np.random.default_rng(0))
    assert list(sets) == ["Hand"] and np.array_equal(sets["Hand"], MARKERS, equal_nan=True)
    named, loose = entries[:3], entries[3:]
    assert named["id"].tolist() == [(ASSET_ID << 16) | j for j in (1, 2, 3)]
    assert named["flags"].tolist() == [VISIBLE, OCCLUDED, VISIBLE]
    assert_close(named["pos"], np.nan_to_num(MARKERS, nan=0.0).astype(np.float32), atol=0)  # float32 on the wire
    assert_close(points, STRAYS[:1], atol=0)  # the stray seen; the one with a NaN is not
    assert loose["id"].tolist() == [1] and loose["flags"].tolist() == [UNLABELLED]


def test_without_labels_every_visible_point_is_unlabelled_in_a_random_order() -> None:
    sets, entries, points = frame_entries(MARKERS, None, "Hand", labelled=False, marker_sets=True, order_rng=np.random.default_rng(1))
    assert sets == {} and len(entries) == len(points) == 2
    assert sorted(map(tuple, points)) == sorted(map(tuple, MARKERS[[0, 2]]))
    assert entries["id"].tolist() == [1, 2] and set(entries["flags"].tolist()) == {UNLABELLED}


def test_shapes_and_packet_size_are_checked() -> None:
    assert checked_unlabelled(np.zeros((4, 2, 3)), 4).shape == (4, 2, 3)
    with pytest.raises(MarkerDataError, match=r"^unlabelled: shape \(3, 2, 3\) is not \(T=4, K, 3\)"):
        checked_unlabelled(np.zeros((3, 2, 3)), 4)
    check_fits("Hand", ["a", "b"], 2)
    with pytest.raises(MarkerDataError, match="may not fit one NatNet packet"):
        check_fits("Hand", [f"m{j}" for j in range(5000)], 5000)
