"""Held-marker filter passes stepped in lockstep (`Lockstep`): each is the filter's own pass to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration.recording_passes import _run
from artic_est.errors import TrackingError
from artic_est.sources import simulate
from artic_est.tracking.lockstep import Lockstep

from conftest import INDEX_FINGER, ROOT

GLOVE_COUPLED = ROOT / "plugins" / "hand" / "glove_coupled.yaml"


def held_recording(model: MarkerModel, frames: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Times (T,) [s] and the markers a gated pass used (T, M, 3) [m], NaN elsewhere, with a 0.2 s gap that restarts the track."""
    data, _ = simulate(model, seconds=frames / 240.0, rate=240.0, noise=0.003, occlusion=0.1, seed=seed)
    markers = data.markers.copy()
    markers[frames // 2 : frames // 2 + 48] = np.nan  # 0.2 s > reacquire_after_s: a restart by IK
    used = _run(model, data.times, markers, True).used
    return data.times, np.where(used[..., None], markers, np.nan)


@pytest.mark.parametrize("path", [INDEX_FINGER, GLOVE_COUPLED], ids=["index_finger", "glove_coupled"])
def test_lockstep_passes_are_the_filters_own_to_the_bit(path):
    """The finger (q advanced in the kernels) and the coupled glove (a floating base: q advanced by Pinocchio; couplings)."""
    model = MarkerModel.from_yaml(path)
    times, held = held_recording(model, 240, seed=1)
    rng = np.random.default_rng(0)
    ps = [model.p + 0.3 * model.params.std * rng.normal(size=len(model.p)) for _ in range(3)]
    predicted, likelihood = Lockstep(model, 3).run(ps, times, held, jerk_psd=2.0 * model.jerk_psd)
    for b, p in enumerate(ps):
        own = _run(model.with_params(p), times, held, False, gate_probability=1.0, jerk_psd=2.0 * model.jerk_psd)
        assert np.array_equal(predicted[b], own.predicted, equal_nan=True)
        assert likelihood[b] == own.likelihood
    # lost in the gap (frames 120-167); the held markers restart a frame after the gated pass did (at 168), then update
    assert np.isnan(predicted[:, 150:170]).all() and not np.isnan(predicted[:, 170]).any()
    assert len({float(v) for v in likelihood}) == 3  # the parameters matter


def test_lockstep_passes_each_with_its_own_jerk_densities_are_the_filters_own_to_the_bit():
    model = MarkerModel.from_yaml(INDEX_FINGER)
    times, held = held_recording(model, 240, seed=3)
    psds = model.jerk_psd * np.array([[1.0, 1.0, 1.0, 1.0], [10.0, 1.0, 1.0, 0.1], [1.0, 0.3, 3.0, 1.0]])
    predicted, likelihood = Lockstep(model, 3).run([model.p] * 3, times, held, psds)
    for b, psd in enumerate(psds):
        own = _run(model, times, held, False, gate_probability=1.0, jerk_psd=psd)
        assert np.array_equal(predicted[b], own.predicted, equal_nan=True)
        assert likelihood[b] == own.likelihood
    assert len({float(v) for v in likelihood}) == 3  # the densities matter


def test_lockstep_refuses_inf_time_going_backwards_and_more_filters_than_it_holds():
    model = MarkerModel.from_yaml(INDEX_FINGER)
    times, held = held_recording(model, 40, seed=2)
    bad = held.copy()
    bad[30, 0] = np.inf
    lockstep = Lockstep(model, 1)
    with pytest.raises(TrackingError, match="contains inf; write NaN"):
        lockstep.run([model.p], times, bad)
    backwards = times.copy()
    backwards[30] = backwards[28]
    with pytest.raises(TrackingError, match="time goes backwards"):
        lockstep.run([model.p], backwards, held)
    with pytest.raises(ValueError, match="2 parameter vectors for a lockstep of 1"):
        lockstep.run([model.p, model.p], times, held)
    with pytest.raises(ValueError, match="2 rows of jerk densities for 1 parameter vectors"):
        lockstep.run([model.p], times, held, np.stack([model.jerk_psd] * 2))
