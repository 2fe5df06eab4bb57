"""Property tests over models, seeds and timing (hypothesis): what must hold for any input."""

from __future__ import annotations

import copy

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from artic_est.body.model import MarkerModel
from artic_est.kernels import gated_update
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, ROOT, assert_close

MODELS = {path.stem if path.stem != "model" else path.parent.name: MarkerModel.from_yaml(path)
          for path in (INDEX_FINGER, CHAIN, CHAIN_FLOATING, ROOT / "plugins" / "hand" / "model.yaml")}
FD_STEP = 1e-6
PROPERTY = settings(max_examples=25, deadline=None)


@PROPERTY
@given(name=st.sampled_from(sorted(MODELS)), seed=st.integers(0, 10_000))
def test_dh_dq_matches_finite_differences_anywhere(name, seed):
    model = MODELS[name]
    rng = np.random.default_rng(seed)
    q = model.random_configuration(rng)
    if model.floating:
        q = model.integrate(q, rng.normal(0.0, 0.5, model.nv) * np.r_[np.full(6, 1.0), np.zeros(model.nv - 6)])
    jac = model.dh_dq(model.p, q)
    k = int(rng.integers(model.nv))
    e = np.zeros(model.nv)
    e[k] = FD_STEP
    numeric = (model.positions(model.integrate(q, e)) - model.positions(model.integrate(q, -e))) / (2 * FD_STEP)
    assert np.abs(jac[:, :, k] - numeric).max() < 1e-6


@PROPERTY
@given(
    name=st.sampled_from(sorted(MODELS)),
    seed=st.integers(0, 10_000),
    steps=st.lists(st.floats(1e-4, 0.05), min_size=5, max_size=40),
    occlusion=st.floats(0.0, 0.9),
)
def test_covariance_stays_symmetric_positive_definite_for_any_timing(name, seed, steps, occlusion):
    model = MODELS[name]
    data, _ = simulate(model, seconds=1.0, rate=240.0, occlusion=occlusion, seed=seed)
    ekf = JerkEKF(model)
    t = 0.0
    for k, dt in enumerate(steps):
        t += dt
        if k % 3 == 0 and ekf.initialized:
            ekf.predict(t)  # an output between frames
        else:
            ekf.step(t, data.markers[k % len(data.markers)])
        if ekf.initialized:
            assert np.array_equal(ekf.cov, ekf.cov.T)
            assert np.linalg.eigvalsh(ekf.cov).min() > 0
            assert np.all(ekf.q >= model.lower - 1e-12) and np.all(ekf.q <= model.upper + 1e-12)


@PROPERTY
@given(name=st.sampled_from(sorted(MODELS)), seed=st.integers(0, 10_000), dt=st.floats(1e-4, 0.1))
def test_a_frame_with_every_marker_missing_is_a_pure_prediction(name, seed, dt):
    model = MODELS[name]
    data, _ = simulate(model, seconds=0.5, rate=200.0, seed=seed)
    ekf = JerkEKF(model)
    for t, frame in list(data)[:20]:
        ekf.step(t, frame)
    twin = copy.deepcopy(ekf)
    t = ekf.time + dt
    stepped = ekf.step(t, np.full((model.n_markers, 3), np.nan))
    predicted = twin.predict(t)  # the twin stays at its last update
    assert_close(stepped.q, predicted.q, atol=0)
    assert_close(np.r_[stepped.qd, stepped.qdd, stepped.q_std], np.r_[predicted.qd, predicted.qdd, predicted.q_std], atol=0)


@PROPERTY
@given(nv=st.integers(1, 20), m=st.integers(1, 12), seed=st.integers(0, 10_000))
def test_update_never_increases_any_variance(nv, m, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3 * nv, 3 * nv))
    cov = a @ a.T * 1e-3 + 1e-6 * np.eye(3 * nv)
    before = np.diag(cov).copy()
    jac = rng.normal(size=(m, 3, nv)) * 0.05
    frame = rng.normal(size=(m, 3)) * 0.002
    frame[rng.random(m) < 0.3] = np.nan
    args = (np.zeros(2 * nv), jac, frame, np.zeros((m, 3)), np.full(m, 0.003**2), 1e9, np.zeros((0, nv)), np.zeros(0), np.zeros(0))
    outs = (np.zeros(nv), np.zeros(m, bool), np.zeros(m, bool), np.zeros(nv))
    gated_update(cov, *args, *outs)
    assert np.all(np.diag(cov) <= before * (1 + 1e-9))
    assert np.linalg.eigvalsh(cov).min() > -1e-12
