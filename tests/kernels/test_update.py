"""The measurement-update kernels (kernels/update.py) against the dense Kalman update, on both the loop and BLAS paths."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.kernels.update import BLAS_MIN_NV, _mahalanobis3, _solve_in_place, gated_update, persistent_gating

from conftest import assert_close

GATE = 16.27  # chi-square, 3 dof, p = 0.001


def problem(nv: int, n_markers: int, seed: int):
    """A random prior (3 nv, 3 nv), Jacobians (M, 3, nv), predicted positions and a frame 0.3 mm off them (σ ~ 1 mm)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3 * nv, 3 * nv))
    cov = (a @ a.T + 3 * nv * np.eye(3 * nv)) * 1e-4
    jac = rng.normal(size=(n_markers, 3, nv)) * 0.05
    positions = rng.normal(size=(n_markers, 3)) * 0.1
    frame = positions + rng.normal(size=(n_markers, 3)) * 3e-4
    variance = rng.uniform(0.5, 2.0, n_markers) * 1e-6
    return cov, jac, positions, frame, variance


def run(cov, jac, frame, positions, variance, coupling=None, coupling_residual=None, coupling_variance=None, gate=GATE):
    """gated_update on copies: (P after, [qd | qdd] correction, dq, used, gated, q_std, returned tuple)."""
    n_markers, _, nv = jac.shape
    coupling = np.zeros((0, nv)) if coupling is None else coupling
    coupling_residual = np.zeros(len(coupling)) if coupling_residual is None else coupling_residual
    coupling_variance = np.ones(len(coupling)) if coupling_variance is None else coupling_variance
    cov, va = cov.copy(), np.zeros(2 * nv)
    dq, used, gated, q_std = np.empty(nv), np.zeros(n_markers, bool), np.zeros(n_markers, bool), np.empty(nv)
    couplings = (coupling, coupling_residual, coupling_variance)
    out = gated_update(cov, va, jac, frame, positions, variance, gate, *couplings, dq, used, gated, q_std)
    return cov, va, dq, used, gated, q_std, out


def dense_update(cov, rows, residual, variance):
    """The Kalman update of a measurement that sees q only: H = [rows, 0, 0]; (P after, dx, NIS, log det S)."""
    nv = rows.shape[1]
    h = np.zeros((len(rows), cov.shape[0]))
    h[:, :nv] = rows
    s = h @ cov @ h.T + np.diag(variance)
    gain = cov @ h.T @ np.linalg.inv(s)
    return cov - gain @ h @ cov, gain @ residual, residual @ np.linalg.solve(s, residual), np.linalg.slogdet(s)[1]


@pytest.mark.parametrize("nv", [3, BLAS_MIN_NV + 2], ids=["loops", "blas"])
def test_the_update_is_the_dense_kalman_update(nv: int) -> None:
    cov, jac, positions, frame, variance = problem(nv, 6, seed=nv)
    frame[4] = np.nan  # missing: left out
    coupling, coupling_residual, coupling_variance = np.eye(nv)[:1] - np.eye(nv)[1:2], np.array([0.01]), np.array([1e-4])
    after, va, dq, used, gated, q_std, (nis, n_used, n_gated, logdet) = run(
        cov, jac, frame, positions, variance, coupling, coupling_residual, coupling_variance
    )
    keep = [0, 1, 2, 3, 5]
    rows = np.concatenate([jac[keep].reshape(-1, nv), coupling])
    residual = np.concatenate([(frame - positions)[keep].ravel(), coupling_residual])
    expected, dx, expected_nis, expected_logdet = dense_update(cov, rows, residual, np.r_[np.repeat(variance[keep], 3), coupling_variance])
    assert (n_used, n_gated) == (5, 0) and used.tolist() == [True] * 4 + [False, True] and not gated.any()
    assert_close(after, expected, atol=1e-12, rtol=1e-8)
    assert_close(dq, dx[:nv], atol=1e-12, rtol=1e-8)
    assert_close(va, dx[nv:], atol=1e-12, rtol=1e-8)
    assert_close(q_std, np.sqrt(np.diag(expected)[:nv]), atol=1e-12, rtol=1e-8)
    assert nis == pytest.approx(expected_nis, rel=1e-7) and logdet == pytest.approx(expected_logdet, rel=1e-9)


@pytest.mark.parametrize("nv", [3, BLAS_MIN_NV + 2], ids=["loops", "blas"])
def test_a_marker_far_off_is_gated_and_the_rest_update_without_it(nv: int) -> None:
    cov, jac, positions, frame, variance = problem(nv, 4, seed=10 + nv)
    frame[1] += 0.05  # 5 cm off: far outside its 1 mm noise and the prior
    after, _, dq, used, gated, _, (_, n_used, n_gated, _) = run(cov, jac, frame, positions, variance)
    without, _, _, _, _, _, _ = run(cov, np.delete(jac, 1, axis=0), np.delete(frame, 1, axis=0), np.delete(positions, 1, axis=0),
                                    np.delete(variance, 1))  # fmt: skip
    assert (n_used, n_gated) == (3, 1) and gated.tolist() == [False, True, False, False] and not used[1]
    assert_close(after, without, atol=1e-14, rtol=1e-10)


def test_an_inf_or_an_empty_frame_changes_nothing() -> None:
    cov, jac, positions, frame, variance = problem(3, 3, seed=3)
    frame[0, 1] = np.inf
    after, va, _, _, _, _, out = run(cov, jac, frame, positions, variance)
    assert out[1] == -1 and np.array_equal(after, cov) and not va.any()
    after, va, dq, used, _, q_std, out = run(cov, jac, np.full_like(frame, np.nan), positions, variance)
    assert out == (0.0, 0, 0, 0.0) and np.array_equal(after, cov) and not dq.any() and not used.any()
    assert_close(q_std, np.sqrt(np.diag(cov)[:3]), atol=0)


def test_persistent_gating_measures_the_longest_unbroken_run() -> None:
    since = np.full(3, np.inf)
    assert persistent_gating(since, np.array([True, False, False]), np.array([False, True, False]), 1.0) == 0.0
    assert persistent_gating(since, np.array([False, False, False]), np.array([True, True, False]), 1.5) == 0.5
    assert persistent_gating(since, np.array([False, True, False]), np.array([True, False, False]), 2.5) == 1.0
    assert since.tolist() == [1.5, np.inf, np.inf]  # marker 1 used at 2.5: its run reset; marker 2 missing throughout


def test_the_small_solvers_agree_with_numpy() -> None:
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(5, 5)), rng.normal(size=(5, 2))
    a[0, 0] = 0.0  # a pivot is needed
    x = b.copy()
    _solve_in_place(a.copy(), x)
    assert_close(x, np.linalg.solve(a, b), atol=1e-12)
    m = rng.normal(size=(3, 3))
    s, r = m @ m.T + np.eye(3), rng.normal(size=3)
    assert _mahalanobis3(s, r) == pytest.approx(r @ np.linalg.solve(s, r), rel=1e-12)
