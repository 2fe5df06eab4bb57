"""JerkEKF on simulated recordings with known truth, and the kernels it steps with against textbook algebra."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.stats import chi2

from artic_est.body.model import MarkerModel
from artic_est.errors import TrackingError
from artic_est.kernels import gated_update, jerk_transition, predict_covariance
from artic_est.sources.base import MarkerData
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import filter_recording

from conftest import CHAIN_FLOATING, assert_close
from tracks import SETTLE_S, random_spd, scores, transition_matrix

# kernels against textbook algebra --------------------------------------------------------------


def test_prediction_kernel_equals_dense_f_p_ft_plus_q():
    rng = np.random.default_rng(0)
    nv, dt = 5, 0.0021
    psd = rng.uniform(1.0, 1e4, nv)
    cov = random_spd(rng, 3 * nv) * 1e-3
    f = transition_matrix(dt, nv)
    _, qn = jerk_transition(dt)
    q = np.kron(qn, np.diag(psd))
    expected = f @ cov @ f.T + q
    predict_covariance(cov, dt, psd)
    assert_close(cov, expected, atol=1e-12, rtol=1e-10)


def test_two_short_predictions_compose_into_one_long_one():
    rng = np.random.default_rng(1)
    nv = 4
    psd = rng.uniform(10.0, 1e4, nv)
    cov = random_spd(rng, 3 * nv) * 1e-3
    split = cov.copy()
    predict_covariance(split, 0.001, psd)
    predict_covariance(split, 0.00108, psd)
    predict_covariance(cov, 0.00208, psd)
    assert_close(split, cov, atol=1e-12, rtol=1e-9)


@pytest.mark.parametrize("nv", [4, 16], ids=["loops", "blas"])
def test_update_kernel_equals_joseph_form_kalman_update(nv):
    """The information-form update on the q block equals the textbook EKF update with full S."""
    rng = np.random.default_rng(2)
    m = 6
    cov = random_spd(rng, 3 * nv) * 1e-3
    jac = rng.normal(size=(m, 3, nv)) * 0.05
    residual = rng.normal(size=(m, 3)) * 0.002
    residual[2] = np.nan  # one missing marker: its rows dropped
    variance = np.full(m, 0.003**2)
    coupling, coupling_residual, coupling_variance = rng.normal(size=(1, nv)), np.array([0.01]), np.array([0.1**2])
    # textbook: H = [J, 0, 0] on the visible markers plus the coupling row, Joseph form
    visible = ~np.isnan(residual[:, 0])
    h = np.zeros((3 * visible.sum() + 1, 3 * nv))
    h[:-1, :nv] = jac[visible].reshape(-1, nv)
    h[-1, :nv] = coupling[0]
    r_mat = np.diag(np.r_[np.repeat(variance[visible], 3), coupling_variance])
    s = h @ cov @ h.T + r_mat
    gain = cov @ h.T @ np.linalg.inv(s)
    z = np.r_[residual[visible].reshape(-1), coupling_residual]
    i_kh = np.eye(3 * nv) - gain @ h
    expected_cov = i_kh @ cov @ i_kh.T + gain @ r_mat @ gain.T
    expected_dx = gain @ z
    expected_nis = z @ np.linalg.solve(s, z)

    va = np.zeros(2 * nv)
    dq, used, gated, q_std = np.zeros(nv), np.zeros(m, bool), np.zeros(m, bool), np.zeros(nv)
    frame, positions = np.nan_to_num(residual, nan=0.0), np.zeros((m, 3))
    frame[2] = np.nan
    nis, n_used, n_gated, logdet = gated_update(
        cov, va, jac, frame, positions, variance, 1e9, coupling, coupling_residual, coupling_variance, dq, used, gated, q_std
    )
    assert logdet == pytest.approx(np.linalg.slogdet(s)[1], rel=1e-9)
    assert (n_used, n_gated) == (5, 0) and used.tolist() == visible.tolist()
    assert_close(np.r_[dq, va], expected_dx, atol=1e-12)
    assert_close(cov, expected_cov, atol=1e-12)
    assert nis == pytest.approx(expected_nis, rel=1e-9)
    assert_close(q_std, np.sqrt(np.diag(expected_cov)[:nv]), atol=1e-12)


# the filter on simulated recordings ------------------------------------------------------------


def test_rmse_and_two_sigma_coverage_on_the_reference_finger(finger, recording):
    data, truth = recording
    track, _ = filter_recording(finger, data)
    rmse, coverage = scores(finger, track, truth)
    assert np.all(rmse < np.radians([2.0, 2.0, 5.0, 9.0])), np.degrees(rmse)
    assert np.all((coverage >= 0.85) & (coverage <= 0.99)), coverage
    assert rmse[0] < rmse[3]  # MCP (five markers) better than DIP (one)


def test_nis_is_chi_square_consistent(finger, recording):
    data, _ = recording
    track, _ = filter_recording(finger, data)
    settled = track.time > SETTLE_S
    ratio = track.nis[settled].sum() / track.dof[settled].sum()
    assert 0.9 < ratio < 1.1


def test_update_with_every_marker_missing_equals_a_pure_prediction(finger, recording):
    data, _ = recording
    ekf = JerkEKF(finger)
    for t, frame in list(data)[:100]:
        ekf.step(t, frame)
    twin = copy.deepcopy(ekf)
    t = ekf.time + 1 / 480
    updated = ekf.step(t, np.full((finger.n_markers, 3), np.nan))
    predicted = twin.predict(t)
    assert_close(updated.q, predicted.q, atol=0)
    assert_close(np.r_[updated.qd, updated.qdd], np.r_[predicted.qd, predicted.qdd], atol=0)
    assert_close(updated.q_std, predicted.q_std, atol=0)
    assert updated.dof == 0 and not updated.used.any()


def test_a_frame_exposed_before_the_latest_prediction_is_still_taken(finger, recording):
    """A control loop predicts to its now; the frame exposed just before arrives after it: step takes it as if no predict() came."""
    data, _ = recording
    frames = list(data)
    ekf = JerkEKF(finger)
    for t, frame in frames[:100]:
        ekf.step(t, frame)
    twin = copy.deepcopy(ekf)
    t, frame = frames[100]
    ekf.predict(t + 0.004)  # the loop's now, past the frame's exposure
    late = ekf.step(t, frame)
    plain = twin.step(t, frame)
    assert_close(late.q, plain.q, atol=1e-12)
    assert_close(late.q_std, plain.q_std, atol=1e-12)
    with pytest.raises(TrackingError, match="time goes backwards"):
        ekf.step(t - 0.01, frame)  # older than the last update: refused


def test_warm_up_leaves_the_filter_as_it_was(finger, recording):
    """warm_up() loads the kernels on a twin: the filter is not started, and its run equals one without it."""
    data, _ = recording
    warmed, plain = JerkEKF(finger, record=True), JerkEKF(finger, record=True)
    warmed.warm_up()
    assert not warmed.initialized and warmed.history is not None and len(warmed.history.time) == 0
    for t, frame in list(data)[:50]:
        a, b = warmed.step(t, frame), plain.step(t, frame)
    assert_close(a.q, b.q, atol=0)
    assert_close(a.q_std, b.q_std, atol=0)


def test_covariance_stays_symmetric_positive_definite_over_1e5_steps(finger):
    data, _ = simulate(finger, seconds=1e5 / 480, rate=480.0, occlusion=0.2, bursts=2.0, burst_s=0.3, seed=5)
    ekf = JerkEKF(finger)
    for k, (t, frame) in enumerate(data):
        ekf.step(t, frame)
        if k % 5000 == 0:
            assert np.array_equal(ekf.cov, ekf.cov.T)
            np.linalg.cholesky(ekf.cov)
    assert np.array_equal(ekf.cov, ekf.cov.T)
    assert np.linalg.eigvalsh(ekf.cov).min() > 0


def test_recovers_within_0_3_s_after_a_half_second_total_occlusion(finger):
    data, truth = simulate(finger, seconds=5.0, rate=480.0, noise=0.003, occlusion=0.1, seed=7)
    markers = data.markers.copy()
    markers[(data.times >= 3.0) & (data.times < 3.5)] = np.nan
    track, _ = filter_recording(finger, MarkerData(data.times, markers, data.labels, data.rate))
    nominal, _ = scores(finger, track, truth, SETTLE_S, 3.0)
    after, _ = scores(finger, track, truth, 3.7, 3.8)
    assert np.sqrt(np.mean(after**2)) < 2 * np.sqrt(np.mean(nominal**2))


def test_a_marker_thrown_3_cm_is_gated_and_moves_nothing(finger, recording):
    data, truth = recording
    ekf = JerkEKF(finger)
    frames = list(data)
    for t, frame in frames[:960]:
        ekf.step(t, frame)
    t, frame = frames[960]
    frame = truth.markers_clean[960] + 0.0  # all visible
    thrown = frame.copy()
    thrown[3] += np.array([0.0, 0.03, 0.0])
    clean, without = copy.deepcopy(ekf), copy.deepcopy(ekf)
    est = ekf.step(t, thrown)
    reference = clean.step(t, frame)
    missing = frame.copy()
    missing[3] = np.nan
    skipped = without.step(t, missing)
    assert est.gated[3] and not est.used[3] and est.used.sum() == 6
    assert_close(est.q, skipped.q, atol=1e-12)  # exactly as if the marker were not there
    assert np.all(np.abs(finger.difference(reference.q, est.q)) <= 2 * reference.q_std)


def test_label_swaps_and_outliers_are_gated(finger):
    data, truth = simulate(finger, seconds=4.0, rate=480.0, occlusion=0.05, outliers=0.01, swaps=1.0, seed=11)
    track, _ = filter_recording(finger, data)
    bad = truth.outliers | truth.swapped
    settled = track.time > SETTLE_S
    caught = track.gated[settled][bad[settled]].mean()
    assert caught > 0.9
    rmse, coverage = scores(finger, track, truth)
    assert np.all(rmse < np.radians([2.5, 2.5, 6.0, 10.0])), np.degrees(rmse)


def test_reacquires_by_ik_after_the_pose_jumps(finger):
    """A jump no motion model explains (two recordings spliced): the track is lost, then re-acquired."""
    first, truth1 = simulate(finger, seconds=2.0, noise=0.002, seed=1)
    second, truth2 = simulate(finger, seconds=2.0, noise=0.002, seed=2)
    times = np.r_[first.times, second.times + 2.0 + 1 / 480]
    markers = np.concatenate([first.markers, second.markers])
    ekf = JerkEKF(finger)
    estimates = [ekf.step(t, f) for t, f in zip(times, markers)]
    assert any(e.reacquired for e in estimates[len(first.times) + 1 :])
    tail = [finger.difference(truth2.q[k], estimates[len(first.times) + k].q) for k in range(480, 960)]
    assert np.sqrt(np.mean(np.square(tail))) < np.radians(5.0)


def test_estimates_stay_inside_the_joint_limits(finger):
    data, _ = simulate(finger, seconds=3.0, noise=0.006, occlusion=0.3, speed=2.0, seed=4)
    track, _ = filter_recording(finger, data)
    assert np.all(track.q >= finger.lower - 1e-12) and np.all(track.q <= finger.upper + 1e-12)


def test_estimates_carry_a_copy_of_the_q_covariance(finger, recording):
    """Estimate.q_cov is the state's q block at its time (predicted between frames), a copy the filter never changes."""
    data, _ = recording
    ekf = JerkEKF(finger)
    nv = finger.nv
    kept = []
    for t, frame in zip(data.times[:100], data.markers[:100]):
        estimate = ekf.step(t, frame)
        assert_close(estimate.q_cov, ekf.cov[:nv, :nv], atol=0.0)
        assert_close(np.sqrt(np.diag(estimate.q_cov)), estimate.q_std, rtol=1e-12)
        predicted = ekf.predict(t + 1e-3)
        assert_close(np.sqrt(np.diag(predicted.q_cov)), predicted.q_std, rtol=1e-12)
        assert np.all(np.diag(predicted.q_cov) >= np.diag(estimate.q_cov))
        kept += [(estimate.q_cov, estimate.q_cov.copy()), (predicted.q_cov, predicted.q_cov.copy())]
    for held, value in kept:
        assert_close(held, value, atol=0.0)  # later steps left it alone


def test_an_estimate_before_the_first_markers_has_an_infinite_covariance(finger):
    estimate = JerkEKF(finger).step(0.0, np.full((finger.n_markers, 3), np.nan))
    assert np.all(np.isinf(np.diag(estimate.q_cov))) and np.all(estimate.q_cov[~np.eye(finger.nv, dtype=bool)] == 0)


def test_a_floating_base_model_tracks():
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    data, truth = simulate(model, seconds=4.0, rate=240.0, noise=0.002, occlusion=0.1, seed=2)
    track, _ = filter_recording(model, data)
    rmse, coverage = scores(model, track, truth)
    assert np.all(rmse[:3] < 0.003) and np.all(rmse[3:6] < np.radians(3.0)), rmse
    assert np.all(coverage > 0.8), coverage


def test_coupling_pulls_the_follower_toward_its_ratio(finger, recording):
    from dataclasses import replace

    from artic_est.config import CouplingConfig

    data, _ = recording
    coupled = MarkerModel(replace(finger.config, couplings=(CouplingConfig("dip_flex", "pip_flex", 2 / 3, 0.01),)))
    free_track, _ = filter_recording(finger, data)
    coupled_track, _ = filter_recording(coupled, data)
    pip, dip = coupled.joint_tangent_index("pip_flex"), coupled.joint_tangent_index("dip_flex")
    gap = lambda track: np.mean(np.abs(track.q[480:, dip] - 2 / 3 * track.q[480:, pip]))  # noqa: E731
    assert gap(coupled_track) < 0.5 * gap(free_track)
    assert np.all(coupled_track.dof[coupled_track.dof > 0] % 3 == 1)  # 3 per marker + 1 coupling


# bad input ------------------------------------------------------------------------------------


def test_bad_frames_are_refused_with_a_clear_error(finger, recording):
    data, _ = recording
    ekf = JerkEKF(finger)
    ekf.step(0.0, data.markers[0])
    with pytest.raises(TrackingError, match="shape"):
        ekf.step(0.01, np.zeros((3, 3)))
    bad = data.markers[1].copy()
    bad[0, 0] = np.inf
    state = copy.deepcopy(ekf.cov)
    with pytest.raises(TrackingError, match="inf"):
        ekf.step(0.01, bad)
    with pytest.raises(TrackingError, match="backwards"):
        ekf.step(-1.0, data.markers[1])
    ekf.step(0.02, data.markers[2])  # still usable afterwards
    assert np.isfinite(ekf.cov).all() and not np.array_equal(ekf.cov, state)


def test_first_frames_without_markers_wait_for_data(finger, recording):
    data, _ = recording
    ekf = JerkEKF(finger)
    empty = ekf.step(0.0, np.full((finger.n_markers, 3), np.nan))
    assert not ekf.initialized and np.all(np.isinf(empty.q_std))
    with pytest.raises(TrackingError, match="first frame"):
        ekf.predict(0.001)
    est = ekf.step(0.002, data.markers[0])
    assert ekf.initialized and est.reacquired and np.all(np.isfinite(est.q_std))


def test_gate_threshold_is_the_chi_square_quantile(finger):
    assert JerkEKF(finger, gate_probability=0.99).gate == pytest.approx(chi2.ppf(0.99, 3))
