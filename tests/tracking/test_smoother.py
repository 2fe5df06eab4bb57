"""The RTS smoother over a recorded filter: better than the filter on a simulated recording, its step the textbook one,
and the glove's joints the markers leave to the prior kept from the filter."""

from __future__ import annotations

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.kernels import jerk_transition
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import filter_recording, smoothed_track, track_recording
from artic_est.tracking.smoother import fall_back_to_filter, prior_dominated, rts_smooth

from conftest import INDEX_FINGER, assert_close
from hands import FINGERS, GLOVE, HAND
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


@pytest.fixture(scope="module")
def glove_run():
    """The glove (two markers a finger: the PIP/DIP split left to the prior), simulated 5 s at 100 Hz, filtered."""
    glove = MarkerModel.from_yaml(GLOVE)
    data, truth = simulate(glove, seconds=5.0, rate=100.0, noise=0.003, occlusion=0.1, seed=0)
    filtered, ekf = filter_recording(glove, data, record=True)
    return glove, data, truth, filtered, ekf.history


def test_on_the_glove_the_joints_left_to_the_prior_are_not_smoothed_worse_than_filtered(glove_run):
    """The plain backward pass smooths the glove's PIP/DIP split with a σ it does not have (coverage 0.45-0.67 here;
    RMSE up to 1.13x the filter's on other seeds); kept from the filter, conditioned on the smoothed MCP, every joint
    is as good or better with the filter's coverage, the MCP still smoothed."""
    glove, data, truth, filtered, history = glove_run
    raw = rts_smooth(glove, history)
    guarded = fall_back_to_filter(glove, raw, history, data.times, data.markers)
    rmse_f, coverage_f = scores(glove, filtered, truth)
    (rmse_raw, coverage_raw), (rmse, coverage) = (scores(glove, smoothed_track(glove, s, filtered), truth) for s in (raw, guarded))
    ratio = rmse / rmse_f
    split = [glove.joint_tangent_index(f"{f}_{j}") for f in FINGERS for j in ("pip", "dip")]
    mcp = [glove.joint_tangent_index(f"{f}_mcp_{j}") for f in FINGERS for j in ("abd", "flex")]
    assert np.all(coverage_raw[split] < 0.75), coverage_raw[split]  # the case this guards: overconfident
    assert np.all(coverage[split] >= coverage_f[split] - 0.03), (coverage[split], coverage_f[split])
    assert np.all(ratio <= 1.0), dict(zip(glove.tangent_names, ratio.round(3)))
    assert np.all(ratio[mcp] < 0.7), ratio[mcp]
    assert set(guarded.kept_joints) == {glove.tangent_names[k] for k in split} and guarded.kept_filtered == 0
    assert min(np.linalg.eigvalsh(c).min() for c in guarded.cov[::50]) > -1e-12  # the conditioned covariance stays PSD


@pytest.mark.parametrize(("path", "wide", "kept"), [
    (GLOVE, "index_dip", {"index_pip", "index_dip"}),  # both move only index_tip
    (GLOVE, "thumb_ip", {"thumb_ip"}),  # thumb_mcp moves thumb_middle too
    (INDEX_FINGER, "dip_flex", {"dip_flex"}),  # pip_flex moves three markers, dip_flex one
])
def test_a_joint_left_to_the_prior_takes_the_joints_moving_the_same_markers(path, wide, kept):
    model = MarkerModel.from_yaml(path)
    variance = np.full((20, model.nv), 1e-4)  # 0.6°: every joint observed ...
    variance[:, model.joint_tangent_index(wide)] = (0.3 * model.joint_table.span[model.joint_table.names.index(wide)]) ** 2  # ... but one
    assert {model.tangent_names[k] for k in np.flatnonzero(prior_dominated(model, variance))} == kept
    assert not prior_dominated(model, np.full_like(variance, 1e-4)).any()


def test_a_joint_the_filter_held_at_a_limit_is_not_smoothed_away_from_its_markers():
    """Regression: at a limit the filter stops the velocity outwards, and the smoother took that hold as data: the
    hand's ring DIP, its marker seen throughout, was smoothed 50° off over the 0.4 s before the filter touched its
    lower limit (1.37x the filter's RMSE, coverage 0.60). The smoother now corrects what the updates made (its DIP bands
    are still optimistic: coverage 0.71-0.84 against the filter's 0.89-0.95)."""
    hand = MarkerModel.from_yaml(HAND)
    data, truth = simulate(hand, seconds=5.0, rate=480.0, noise=0.003, occlusion=0.1, seed=1)
    filtered, smoothed = track_recording(hand, data, smooth=True)
    (rmse_f, _), (rmse_s, coverage_s) = scores(hand, filtered, truth), scores(hand, smoothed, truth)
    joints = hand.joint_table.v_index
    assert np.all(rmse_s[joints] <= rmse_f[joints]), dict(zip(hand.tangent_names, (rmse_s / rmse_f).round(3)))
    assert np.all(coverage_s[joints] >= 0.65), dict(zip(hand.tangent_names, coverage_s.round(2)))


def test_the_history_records_each_update_as_the_step_from_the_prediction(finger, recording):
    """Where no joint limit acted, the jerk model's prediction from the previous filtered state plus the recorded update
    is the filtered state; a restart records no update."""
    data, _ = recording
    _, ekf = filter_recording(finger, data, record=True)
    h, nv = ekf.history, finger.nv
    lower, upper = finger.joint_table.lower, finger.joint_table.upper
    checked = 0
    for k in range(1, len(h.time)):
        if h.restart[k]:
            assert not np.any(h.update[k])
            continue
        dt, v, a = h.dt[k], h.va_filt[k - 1][:nv], h.va_filt[k - 1][nv:]
        predicted = finger.integrate(h.q_filt[k - 1], (v + 0.5 * dt * a) * dt)
        q = finger.integrate(predicted, h.update[k][:nv])
        inside = [np.all((x > lower) & (x < upper)) for x in (finger.joint_values(predicted), finger.joint_values(q))]
        if all(inside):
            va = np.concatenate([v + dt * a, a]) + h.update[k][nv:]
            assert_close(q, h.q_filt[k], atol=1e-9)
            assert_close(va, h.va_filt[k], atol=1e-6)
            checked += 1
    assert checked > 0.9 * len(h.time)
