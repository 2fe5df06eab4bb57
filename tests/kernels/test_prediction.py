"""The jerk-model prediction kernels (kernels/prediction.py) against the continuous model and dense algebra."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from artic_est.kernels.prediction import jerk_transition, predict_covariance, predict_state

from conftest import assert_close


def random_covariance(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("dt", [1e-3, 1 / 480, 0.05])
def test_the_transition_is_the_white_jerk_model_discretised(dt: float) -> None:
    """Van Loan: expm([[-A, L L'], [0, A']] dt) gives F = expm(A dt) and Q = ∫ expm(A s) L L' expm(A s)' ds."""
    a = np.diag([1.0, 1.0], k=1)  # x' = xd, xd' = xdd, xdd' = white jerk
    ll = np.diag([0.0, 0.0, 1.0])
    block = expm(np.block([[-a, ll], [np.zeros((3, 3)), a.T]]) * dt)
    f_expected = block[3:, 3:].T
    q_expected = f_expected @ block[:3, 3:]
    f, q = jerk_transition(dt)
    assert_close(f, f_expected, atol=1e-15)
    assert_close(q, q_expected, atol=1e-15, rtol=1e-9)


@pytest.mark.parametrize("nv", [1, 4, 9])
def test_predict_covariance_is_f_p_ft_plus_q_by_blocks(nv: int) -> None:
    rng = np.random.default_rng(nv)
    cov, psd, dt = random_covariance(rng, 3 * nv), rng.uniform(1.0, 1e4, nv), 1 / 240
    f3, q3 = jerk_transition(dt)
    f, q = np.kron(f3, np.eye(nv)), np.kron(q3, np.diag(psd))  # the [q | qd | qdd] block layout
    expected = f @ cov @ f.T + q
    predict_covariance(cov, dt, psd)
    assert_close(cov, expected, atol=1e-12, rtol=1e-12)


def test_predict_state_steps_the_velocities_and_returns_the_q_increment() -> None:
    rng = np.random.default_rng(0)
    nv, dt = 3, 0.01
    va = rng.normal(size=2 * nv)
    qd, qdd = va[:nv].copy(), va[nv:].copy()
    cov, q_std = random_covariance(rng, 3 * nv), np.empty(nv)
    dq = predict_state(va, cov, dt, np.ones(nv), np.full(nv, np.inf), q_std)
    assert_close(dq, (qd + 0.5 * dt * qdd) * dt, atol=1e-15)
    assert_close(va, np.r_[qd + qdd * dt, qdd], atol=1e-15)
    assert_close(q_std, np.sqrt(np.diag(cov)[:nv]), atol=0)


def test_a_variance_past_its_cap_is_scaled_down_with_its_correlations_kept() -> None:
    rng = np.random.default_rng(1)
    nv, dt = 2, 0.5
    cov, q_std = random_covariance(rng, 3 * nv), np.empty(nv)
    uncapped = cov.copy()
    predict_covariance(uncapped, dt, np.ones(nv))
    cap = np.array([0.5 * uncapped[0, 0], np.inf])
    predict_state(np.zeros(2 * nv), cov, dt, np.ones(nv), cap, q_std)
    assert cov[0, 0] == pytest.approx(cap[0], rel=1e-12) and q_std[0] == pytest.approx(np.sqrt(cap[0]), rel=1e-12)
    assert_close(cov[1::2, 1::2], uncapped[1::2, 1::2], atol=1e-12)  # coordinate 1's rows untouched
    corr = lambda p: p / np.sqrt(np.outer(np.diag(p), np.diag(p)))  # noqa: E731
    assert_close(corr(cov), corr(uncapped), atol=1e-12)
