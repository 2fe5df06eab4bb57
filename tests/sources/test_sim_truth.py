"""A simulation's ground truth (sources/sim_truth.py): written and read back whole, the design keys alone, its path."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.errors import MarkerDataError
from artic_est.sources import read_truth, simulate, write_truth
from artic_est.sources.sim import TRUTH_KEYS, truth_path

from conftest import CHAIN


@pytest.fixture
def model(model_path) -> MarkerModel:
    return MarkerModel.from_yaml(model_path)


def test_truth_round_trips(model, tmp_path):
    _, truth = simulate(model, seconds=1.0, rate=100.0, occlusion=0.2, bursts=2.0, outliers=0.05, swaps=2.0)
    path = tmp_path / "trial.truth.npz"
    write_truth(path, truth)
    with np.load(path) as npz:
        assert set(TRUTH_KEYS) <= set(npz.files)
        assert list(npz["joints"]) == list(model.joint_names)
    back = read_truth(path)
    arrays = ("time", "q", "qd", "qdd", "params", "markers_clean", "occluded", "outliers", "swapped", "swaps", "bursts", "burst_markers")
    for name in arrays:
        np.testing.assert_array_equal(getattr(back, name), getattr(truth, name), err_msg=name)
    assert back.joints == truth.joints and back.param_names == truth.param_names and back.labels == truth.labels
    assert back.settings == truth.settings and back.n_swaps == truth.n_swaps


def test_read_truth_accepts_the_design_keys_alone_and_names_a_missing_one(tmp_path):
    _, truth = simulate(MarkerModel.from_yaml(CHAIN), seconds=0.2, rate=50.0)
    minimal = {key: np.asarray(getattr(truth, key)) for key in TRUTH_KEYS}
    np.savez(tmp_path / "min.npz", **minimal)
    back = read_truth(tmp_path / "min.npz")
    assert back.n_outliers == 0 and back.n_swaps == 0 and back.occluded.shape == truth.occluded.shape
    del minimal["qd"]
    np.savez(tmp_path / "bad.npz", **minimal)
    with pytest.raises(MarkerDataError, match="qd"):
        read_truth(tmp_path / "bad.npz")


def test_truth_path_is_beside_the_markers():
    assert truth_path("out/trial.c3d") == "out/trial.truth.npz"
    assert truth_path("x.npz") == "x.truth.npz"
