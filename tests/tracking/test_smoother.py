"""The RTS smoother over a recorded filter: better than the filter on a simulated recording, its step the textbook one."""

from __future__ import annotations

import numpy as np

from artic_est.kernels import jerk_transition
from artic_est.tracking.recording import track_recording

from conftest import assert_close
from tracks import random_spd, scores, transition_matrix


def test_smoother_beats_the_filter(finger, recording):
    data, truth = recording
    filtered, smoothed = track_recording(finger, data, smooth=True)
    rmse_f, _ = scores(finger, filtered, truth)
    rmse_s, coverage_s = scores(finger, smoothed, truth)
    assert np.all(rmse_s < 0.8 * rmse_f), (np.degrees(rmse_s), np.degrees(rmse_f))
    # the smoother leans on the motion model over longer windows: its bands are a little optimistic
    assert np.all((coverage_s >= 0.75) & (coverage_s <= 0.999)), coverage_s


def test_rts_step_kernel_equals_the_textbook_smoother_step():
    from artic_est.kernels import rts_step

    rng = np.random.default_rng(9)
    nv, dt = 3, 0.002
    psd = rng.uniform(10.0, 1e3, nv)
    cov_f = random_spd(rng, 3 * nv) * 1e-3
    f = transition_matrix(dt, nv)
    _, qn = jerk_transition(dt)
    cov_p = f @ cov_f @ f.T + np.kron(qn, np.diag(psd))
    cov_s_next = cov_p * 0.5
    delta = rng.normal(size=3 * nv) * 1e-2
    gain = cov_f @ f.T @ np.linalg.inv(cov_p)
    correction, cov_s = rts_step(cov_f, cov_s_next, delta, dt, psd)  # P_p = F P_f F' + Q, the model's own
    assert_close(correction, gain @ delta, atol=1e-12)
    assert_close(cov_s, cov_f + gain @ (cov_s_next - cov_p) @ gain.T, atol=1e-12)
