"""What the calibration tests share (tests/calibration, cli/test_calibrate, files/test_angles, config/test_parse): subjects
whose parameters differ from the config, their recordings and calibrations (conftest's `scenario` and `calibrated`
fixtures), a track's score against its truth."""

from __future__ import annotations

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.identifiability import told_part
from artic_est.calibration.subjects import perturbed_subject
from artic_est.sources import simulate
from artic_est.tracking.recording import track_recording, tracking_errors, tune_jerk_psd

from conftest import INDEX_FINGER, MODELS

NOISE_M = 0.003


def recording(model: MarkerModel, truth: np.ndarray, n: int, rng: np.random.Generator, margin: float = 0.05):
    """Poses (n, nq) inside the limits and their clean markers (n, M, 3) [m] under `truth`."""
    true_model = model.with_params(truth)
    qs = np.array([true_model.random_configuration(rng, margin) for _ in range(n)])
    if model.floating:
        for q in qs:
            q[:3] += rng.normal(0.0, 0.1, 3)
            q[3:7] = rng.normal(size=4)
            q[3:7] /= np.linalg.norm(q[3:7])
    return qs, np.array([true_model.positions(q) for q in qs])


def calibrated_finger():
    """Noisy markers (30, M, 3) [m] of a perturbed index finger and their calibration (20 frames chosen)."""
    finger = MarkerModel.from_yaml(INDEX_FINGER)
    rng = np.random.default_rng(11)
    truth = perturbed_subject(finger, rng)
    _, clean = recording(finger, truth, 30, rng)
    markers = clean + rng.normal(0.0, NOISE_M, clean.shape)
    return markers, calibrate(finger, markers)


def subject(model: MarkerModel, seed: int = 3) -> np.ndarray:
    """A finger 12 % longer than the config, offsets ~3 mm off, the base a few mm off — in what markers can tell.

    The directions the markers cannot tell (`check` names them) are conventions of the config (the
    zero pose): a subject differing there is the same subject with other zero angles, so the
    difference is taken out of them (whitened by the prior, as calibration sees it).
    """
    rng = np.random.default_rng(seed)
    prm = model.params
    delta = np.zeros(len(model.p))
    delta[prm.segments] = 0.12 * model.p[prm.segments]
    delta[prm.offsets] = rng.normal(0.0, 0.003, prm.offsets.stop - prm.offsets.start)
    delta[0:3] = rng.normal(0.0, 0.004, 3)
    return model.p + told_part(model, delta)


def far_turning_reach():
    """tests/models/reach.yaml, a subject of it and 5 s of its motion (480 Hz, 2 mm noise) on which the joint solve on
    200 frames turns the elbow's markers and the base far along their conventions (41 posterior stds rms from the truth):
    (model, truth (P,), data)."""
    model = MarkerModel.from_yaml(MODELS / "reach.yaml")
    truth = perturbed_subject(model, np.random.default_rng([3, 6]), 0.0035, told_only=True)
    data, _ = simulate(model, seconds=5.0, rate=480.0, noise=0.002, seed=6001, params=truth, occlusion=0.1)
    return model, truth, data


def posterior_distance(result, truth: np.ndarray) -> float:
    """RMS over the free parameters of a calibration's error from the truth (P,) in its posterior stds."""
    free = result.std > 0
    return float(np.sqrt(np.mean(((result.params - truth)[free] / result.std[free]) ** 2)))


def scenario():
    """The index finger's `subject` calibrated from 200 frames of one recording; a different recording to track, with its truth."""
    finger = MarkerModel.from_yaml(INDEX_FINGER)
    truth = subject(finger)
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=11, params=truth)
    result = calibrate(finger, rom.markers, frames=200)
    trial, trial_truth = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=12, params=truth)
    return truth, result, trial, trial_truth


def score(model: MarkerModel, data, truth, **options) -> tuple[np.ndarray, np.ndarray]:
    """RMSE (nv,) [rad] and 2σ coverage (nv,) after 0.5 s, the jerk model tuned as `track` does."""
    tuned, _ = tune_jerk_psd(model, data)
    track, _ = track_recording(tuned, data, **options)
    errors = tracking_errors(tuned, track, truth.time, truth.q)[240:]
    return np.sqrt(np.mean(errors**2, axis=0)), np.mean(np.abs(errors) <= 2.0 * track.q_std[240:], axis=0)
