"""Fault injection: what the filter and the smoother survive (gaps, limits, outliers, swaps, fast motion, a real recording).

What the readers and the CLI refuse up front is tested beside them (sources/test_files, sources/test_c3d,
sources/test_c3d_layout, sources/test_udp, sources/test_sequence, cli/test_track); the README's "What it refuses,
and what it survives" lists every case.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.sources.base import MarkerData
from artic_est.sources.files import read_markers
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import filter_recording, track_recording, tracking_errors
from artic_est.tracking.smoother import fall_back_to_filter, rts_smooth

from conftest import INDEX_FINGER, ROOT

RATE = 480.0
GAP = (2.0, 2.4)  # a total gap [s]
REAL = ROOT.parent / "shared" / "data" / "real" / "qualisys_glove_grasp.tsv"
GLOVE = ROOT / "plugins" / "hand" / "glove.yaml"


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def with_total_gap(data: MarkerData, start: float, end: float) -> MarkerData:
    markers = data.markers.copy()
    markers[(data.times >= start) & (data.times < end)] = np.nan
    return MarkerData(data.times, markers, data.labels, data.rate)


def rmse(model: MarkerModel, track, truth, phase) -> np.ndarray:
    """Per-coordinate RMSE of the track's rows whose time is in phase(t)."""
    rows = phase(track.time)
    return np.sqrt(np.mean(tracking_errors(model, track, truth.time, truth.q)[rows] ** 2, axis=0))


def outside_limits(model: MarkerModel, q: np.ndarray) -> float:
    """How far [rad] the configurations (T, nq) pass a joint limit at most (negative: inside)."""
    bounded = np.isfinite(model.lower) & np.isfinite(model.upper)
    return float(np.max(np.maximum(q[:, bounded] - model.upper[bounded], model.lower[bounded] - q[:, bounded])))


def in_gap(t: np.ndarray) -> np.ndarray:
    return (t >= GAP[0]) & (t < GAP[1] + 0.5)  # the gap and the re-acquisition after it


def out_of_gap(t: np.ndarray) -> np.ndarray:
    return ~in_gap(t)


def everywhere(t: np.ndarray) -> np.ndarray:
    return np.ones(len(t), bool)


CASES = {  # simulate() settings per phase of the issue
    "nominal": {"occlusion": 0.1},
    "occlusion and a total gap": {"occlusion": 0.5},
    "outliers and swaps": {"occlusion": 0.1, "outliers": 0.01, "swaps": 1.0},
    "fast": {"occlusion": 0.1, "speed": 3.0},
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_smoother_is_never_worse_than_the_filter_nor_outside_the_limits(finger: MarkerModel, case: str) -> None:
    """Per joint and per phase (seed 0 of the total-gap case went 19° past the MCP limit before the fix)."""
    data, truth = simulate(finger, seconds=5.0, rate=RATE, noise=0.003, seed=0, **CASES[case])
    phases = [everywhere]
    if case == "occlusion and a total gap":
        data = with_total_gap(data, *GAP)
        phases = [in_gap, out_of_gap]
    filtered, smoothed = track_recording(finger, data, smooth=True)
    assert smoothed is not None
    assert outside_limits(finger, smoothed.q) <= 1e-12
    for phase in phases:
        worse = rmse(finger, smoothed, truth, phase) / rmse(finger, filtered, truth, phase)
        assert np.all(worse <= 1.0), (phase.__name__, worse)


def test_a_segment_the_smoother_fits_worse_is_kept_as_filtered(finger: MarkerModel) -> None:
    data, _ = simulate(finger, seconds=2.0, rate=RATE, noise=0.003, occlusion=0.1, seed=1)
    data = with_total_gap(data, 1.0, 1.3)  # two segments: the track restarts after the gap
    _, ekf = filter_recording(finger, data, record=True)
    history = ekf.history
    smoothed = rts_smooth(finger, history)
    restart = history.restart.index(True, 1)
    bent = smoothed.q.copy()
    bent[restart:, finger.joint_tangent_index("pip_flex")] += 0.3  # the second segment smoothed 17° off
    guarded = fall_back_to_filter(finger, dataclasses.replace(smoothed, q=bent), history, data.times, data.markers)
    assert guarded.kept_filtered == 1
    np.testing.assert_array_equal(guarded.q[restart:], np.array(history.q_filt[restart:]))
    np.testing.assert_array_equal(guarded.q[:restart], smoothed.q[:restart])
    assert fall_back_to_filter(finger, smoothed, history, data.times, data.markers).kept_filtered == 0


def test_the_filter_leaves_a_joint_limit_as_soon_as_the_markers_return(finger: MarkerModel) -> None:
    """MCP flexion swings towards its limit while only the metacarpal markers are seen (0.4 s), then stops
    15° inside it: the blind filter runs to the limit; when the markers return it leaves it within 0.1 s."""
    flex = finger.joint_tangent_index("mcp_flex")
    times = np.arange(0.0, 1.6, 1 / RATE)
    q = np.tile(0.5 * (finger.lower + finger.upper), (len(times), 1))
    stop = finger.upper[flex] - np.radians(15.0)
    q[:, flex] = np.minimum(0.3 + 4.0 * np.clip(times - 0.5, 0.0, None), stop)
    frames = np.array([finger.positions(x) for x in q]) + np.random.default_rng(0).normal(0.0, 0.003, (len(times), finger.n_markers, 3))
    hidden = (times >= 0.55) & (times < 0.95)
    frames[np.ix_(hidden, np.arange(2, finger.n_markers))] = np.nan
    ekf = JerkEKF(finger)
    estimates = np.array([ekf.step(t, f).q[flex] for t, f in zip(times, frames)])
    back = int(np.searchsorted(times, 0.95))
    assert estimates[back - 1] >= finger.upper[flex] - np.radians(1.0)  # it did run to the limit, blind
    recovered = np.flatnonzero(np.abs(estimates[back:] - q[back:, flex]) < np.radians(3.0))
    assert len(recovered) and times[back + recovered[0]] - times[back] <= 0.1
    assert np.all(np.abs(estimates[back + recovered[0] :] - q[back + recovered[0] :, flex]) < np.radians(6.0))


@pytest.mark.timeout(240)
@pytest.mark.skipif(not REAL.exists(), reason="the real glove recording is in ../shared/data/real")
def test_on_the_real_glove_the_smoother_keeps_the_hand_with_a_marker_left_out() -> None:
    """The real Qualisys recording, markers left out in turn where the smoother used to lose the hand (63 mm median
    on the thumb's middle marker against the filter's 8.5): the smoother predicts the hidden marker as well as the filter."""
    glove = MarkerModel.from_yaml(GLOVE)
    data = read_markers(REAL, names=glove.marker_names)
    model = calibrate(glove, data.markers, frames=50, times=data.times).model
    for name in ("thumb_middle", "little_middle"):
        i = model.marker_names.index(name)
        hidden = data.markers.copy()
        hidden[:, i] = np.nan
        filtered, smoothed = track_recording(model, MarkerData(data.times, hidden, data.labels, data.rate), smooth=True)
        assert smoothed is not None
        errors = []
        for track in (filtered, smoothed):
            rows = np.searchsorted(data.times, track.time)
            predicted = np.array([model.positions(q)[i] for q in track.q])
            distance = np.linalg.norm(predicted - data.markers[rows, i], axis=1)
            errors.append(np.nanmedian(distance))
        assert errors[1] <= 1.1 * errors[0], (name, 1000 * np.array(errors))


# the command line: interrupted in any phase, and inputs it refuses or warns about ---------------------------


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory, finger: MarkerModel):
    """Two minutes at 480 Hz (57,600 frames): tracking and smoothing it take seconds, time for a signal to land."""
    from artic_est.sources.files import write_markers

    path = tmp_path_factory.mktemp("long") / "two_minutes.npz"
    data, _ = simulate(finger, seconds=120.0, rate=RATE, noise=0.003, occlusion=0.1, seed=2)
    write_markers(path, data)
    return path


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("command", "after_s", "sig", "code"),
    [("track", 0.3, "SIGINT", 130), ("track", 2.0, "SIGTERM", 143), ("calibrate", 1.5, "SIGINT", 130), ("calibrate", 1.0, "SIGTERM", 143)],
    ids=["track-SIGINT-filtering", "track-SIGTERM-later", "calibrate-SIGINT", "calibrate-SIGTERM"],
)
def test_a_signal_in_any_phase_exits_cleanly_and_leaves_no_file(tmp_path, long_recording, command, after_s, sig, code) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / ("angles.npz" if command == "track" else "calib.yaml")
    argv = [sys.executable, "-m", "artic_est.cli", command, "--config", str(INDEX_FINGER), "--markers", str(long_recording),
            "--out", str(out)]  # fmt: skip
    argv += ["--smooth"] if command == "track" else ["--frames", "all"]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        time.sleep(3.0 + after_s)  # start-up (imports, reading) then into the work
        assert process.poll() is None, process.communicate()
        process.send_signal(getattr(signal, sig))
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == code, stderr
    assert "Traceback" not in stderr
    assert sorted(os.listdir(tmp_path)) == []  # no output, no temporary file


def test_an_unreadable_config_is_one_line(tmp_path, capsys) -> None:
    from artic_est.cli import main

    folder = tmp_path / "model.yaml"
    folder.mkdir()  # a folder where the file should be (root reads any file, so a mode cannot make it unreadable here)
    assert main(["track", "--config", str(folder), "--out", str(tmp_path / "a.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(folder) in err[0], err


def test_frames_beyond_the_recording_are_taken_all_with_a_warning_naming_both(tmp_path, capsys, finger: MarkerModel) -> None:
    from artic_est.cli import main
    from artic_est.sources.files import write_markers

    data, _ = simulate(finger, seconds=1.0, rate=120.0, noise=0.002, seed=3)
    markers = tmp_path / "short.npz"
    write_markers(markers, data)
    argv = ["calibrate", "--config", str(INDEX_FINGER), "--markers", str(markers), "--frames", "5000", "--out", str(tmp_path / "c.yaml")]
    assert main(argv) == 0
    assert f"--frames 5000 is more than the recording's {len(data)} frames" in capsys.readouterr().err


def test_a_file_in_cm_is_told_to_say_cm(tmp_path, capsys, finger: MarkerModel) -> None:
    from artic_est.cli import main
    from artic_est.sources.files import write_markers

    data, _ = simulate(finger, seconds=0.5, rate=120.0, seed=4)
    markers = tmp_path / "in_cm.csv"
    write_markers(markers, MarkerData(data.times, data.markers * 100.0, data.labels, data.rate))  # cm values, no units line
    assert main(["track", "--config", str(INDEX_FINGER), "--markers", str(markers), "--out", str(tmp_path / "a.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert "probably in cm" in err and "# units: cm" in err, err
