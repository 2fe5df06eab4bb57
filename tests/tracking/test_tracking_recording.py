"""A whole recording through the filter: the output grid at the prediction rate, its rows' covariance, the jerk model tuned,
which models `track` refines by default."""

from __future__ import annotations

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import filter_recording, refines_by_default

from conftest import assert_close
from tracks import scores


def test_output_grid_at_the_prediction_rate(finger, recording):
    data, truth = recording
    track, _ = filter_recording(finger, data, output_hz=1000.0)
    assert_close(np.diff(track.time), np.full(len(track) - 1, 1e-3), atol=1e-9)
    rmse, _ = scores(finger, track, truth)
    assert np.all(rmse < np.radians([2.0, 2.0, 5.0, 9.0]))


def test_a_tracks_grid_rows_have_their_predicted_covariance(finger, recording):
    """Regression: rows predicted between frames took the last update's covariance (q_std the prediction's)."""
    data, _ = recording
    track, ekf = filter_recording(finger, data.head(1.0), output_hz=1000.0)
    assert_close(np.sqrt(np.einsum("kii->ki", track.q_cov)), track.q_std, rtol=1e-12)
    assert track.log_likelihood == ekf.log_likelihood != 0.0


def test_maximum_likelihood_tuning_follows_the_speed_of_the_motion(finger):
    from artic_est.tracking.recording import tune_jerk_psd

    slow, slow_truth = simulate(finger, seconds=5.0, rate=480.0, occlusion=0.1, seed=8, speed=1.0)
    fast, _ = simulate(finger, seconds=5.0, rate=480.0, occlusion=0.1, seed=8, speed=3.0)
    tuned_slow, scale_slow = tune_jerk_psd(finger, slow, iterations=8)
    _, scale_fast = tune_jerk_psd(finger, fast, iterations=8)
    assert scale_fast > 10 * scale_slow
    default_rmse, _ = scores(finger, filter_recording(finger, slow)[0], slow_truth)
    tuned_rmse, coverage = scores(tuned_slow, filter_recording(tuned_slow, slow)[0], slow_truth)
    assert np.mean(tuned_rmse) < np.mean(default_rmse)
    assert np.all((coverage >= 0.85) & (coverage <= 0.99)), coverage


def test_a_joint_solve_calibration_is_refined_by_default_the_config_is_not(finger, calibrated, tmp_path):
    """`refines_by_default`: a model calibrated from N frames by the joint solve (in code, and loaded from its calibrated
    YAML) is refined by `artic-est track` on a file; an uncalibrated config is not (a whole recording's: test_calibration_recording)."""
    from artic_est.files.angles import write_calibrated_yaml

    _, result = calibrated
    assert refines_by_default(result.model)
    write_calibrated_yaml(tmp_path / "calib.yaml", result)
    assert refines_by_default(MarkerModel.from_yaml(tmp_path / "calib.yaml"))
    assert not refines_by_default(finger)


def test_the_time_per_frame_starts_after_the_kernels_are_warmed_up(finger, recording, monkeypatch):
    """`us_per_frame` is the filter's, not the first load of its compiled kernels (a first `track` on a calibrated model
    reported 1,469 µs a frame where later runs gave 88): the filter is warmed up before the clock starts, its results the
    same."""
    data, _ = recording
    events: list[str] = []
    warm_up, step = JerkEKF.warm_up, JerkEKF.step
    monkeypatch.setattr(JerkEKF, "warm_up", lambda self: (events.append("warm_up"), warm_up(self))[1])
    monkeypatch.setattr(JerkEKF, "step", lambda self, t, frame: (events.append("step"), step(self, t, frame))[1])
    import artic_est.tracking.recording as tracking_recording

    clock = tracking_recording.wallclock.perf_counter
    monkeypatch.setattr(tracking_recording.wallclock, "perf_counter", lambda: (events.append("clock"), clock())[1])
    warmed, _ = filter_recording(finger, data.head(0.2))
    assert events.index("warm_up") < events.index("clock") < events.index("step", events.index("clock"))
    monkeypatch.setattr(JerkEKF, "warm_up", lambda self: None)
    cold, _ = filter_recording(finger, data.head(0.2))
    assert_close(warmed.q, cold.q, atol=0.0)
