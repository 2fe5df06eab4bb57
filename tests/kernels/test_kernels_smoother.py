"""The compiled RTS step (kernels/smoother.py) against the textbook Rauch–Tung–Striebel equations."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.kernels.prediction import jerk_transition
from artic_est.kernels.smoother import rts_step

from conftest import assert_close


@pytest.mark.parametrize("nv", [1, 3])
def test_rts_step_is_the_textbook_smoother(nv: int) -> None:
    """C = P_f F' P_p⁻¹, correction C δ, P_s = P_f + C (P_s,next - P_p) C' (the kernel's sum-of-PSD form is equal)."""
    rng = np.random.default_rng(nv)
    n, dt, psd = 3 * nv, 1 / 120, rng.uniform(10.0, 1e3, nv)
    a = rng.normal(size=(n, n))
    cov_filt = a @ a.T * 1e-3 + 1e-3 * np.eye(n)
    f3, q3 = jerk_transition(dt)
    f, q = np.kron(f3, np.eye(nv)), np.kron(q3, np.diag(psd))
    cov_pred = f @ cov_filt @ f.T + q
    cov_smooth_next = 0.5 * cov_pred  # the next step's smoothed covariance: smaller than its prediction
    delta = rng.normal(size=n) * 1e-2
    correction, cov_smooth = rts_step(cov_filt, cov_smooth_next, delta, dt, psd)
    gain = cov_filt @ f.T @ np.linalg.inv(cov_pred)
    assert_close(correction, gain @ delta, atol=1e-10, rtol=1e-7)
    assert_close(cov_smooth, cov_filt + gain @ (cov_smooth_next - cov_pred) @ gain.T, atol=1e-10, rtol=1e-7)
    assert_close(cov_smooth, cov_smooth.T, atol=0)
    assert np.linalg.eigvalsh(cov_smooth).min() > 0
