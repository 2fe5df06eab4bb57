"""The whole-recording fit's filter passes (recording_passes.py): forked equals serial, new densities reach forked workers,
a re-tune and a re-scaled basis where the first whole stage ends, whole stages while they gain, the likelihood's
gradient, a gated marker counted at the gate, the innovations' whitening against a frame-by-frame computation."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import scipy.linalg

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate, recording
from artic_est.calibration.identifiability import identified_directions
from artic_est.calibration.recording import (
    DIFFERENCE_STEP,
    _recording_basis,
    fit_recording,
    likelihood_gradient,
    recording_information,
    stages,
)
from artic_est.calibration.recording_passes import _Passes, _run, _Whitening
from artic_est.sources import simulate
from artic_est.tracking.ekf import JerkEKF

from conftest import INDEX_FINGER, assert_close
from subjects import subject


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_the_fit_forked_over_two_processes_equals_the_serial_one(finger):
    truth = subject(finger)
    data, _ = simulate(finger, seconds=2.0, rate=480.0, noise=0.003, occlusion=0.1, seed=4, params=truth)
    start = calibrate(finger, data.markers, frames=100)
    begin = finger.with_params(start.params)
    serial = fit_recording(begin, data.times, data.markers, start.information, workers=1)
    forked = fit_recording(begin, data.times, data.markers, start.information, workers=2)
    assert serial.passes == forked.passes and serial.iterations >= 2
    assert_close(forked.params, serial.params, atol=1e-12)
    before = JerkEKF(begin)
    for t, frame in data:
        before.step(t, frame)
    assert forked.log_likelihood > before.log_likelihood  # the fit raised the likelihood


def test_densities_set_after_the_workers_forked_reach_them(finger):
    """`_Passes.set_psd` after a forked batch: the workers (copies of the passes as they forked) run the new densities, the
    same to the bit as passes built with them and run serially; a lone pass too."""
    data, _ = simulate(finger, seconds=1.0, rate=480.0, noise=0.003, occlusion=0.1, seed=5)
    old, new = np.full(finger.nv, 3e3), np.array([1e2, 3e3, 1e4, 3e4])
    ps = [finger.p + d for d in np.random.default_rng(6).normal(0.0, 5e-4, (4, len(finger.p)))]
    forked = _Passes(finger, data.times, data.markers, 2, len(ps), {"jerk_psd": old})
    fresh = _Passes(finger, data.times, data.markers, 1, len(ps), {"jerk_psd": new})
    try:
        held = forked.run(finger.p, len(data)).used.copy()
        before = forked.held(ps, len(data), held)[1]
        forked.set_psd(new)
        after, expected = forked.held(ps, len(data), held), fresh.held(ps, len(data), held)
        assert forked.pool is not None and not np.allclose(before, after[1])
        assert_close(after[1], expected[1], atol=0.0)
        np.testing.assert_array_equal(np.stack(after[0]), np.stack(expected[0]))  # NaN where a filter did not update
        assert forked.run(finger.p, len(data)).likelihood == fresh.run(finger.p, len(data)).likelihood
    finally:
        forked.close()
        fresh.close()


def test_the_densities_are_retuned_where_the_first_whole_stage_ends(finger):
    """`fit_recording(retune=...)`: called once, at the p the first whole stage reached, and its densities are the fit's
    from then on (the likelihood it reports is the pass with them), which adds a whole stage."""
    truth = subject(finger)
    data, _ = simulate(finger, seconds=2.0, rate=480.0, noise=0.003, occlusion=0.1, seed=4, params=truth)
    start = calibrate(finger, data.markers, frames=100)
    begin = finger.with_params(start.params)
    psd, retuned, calls = np.full(finger.nv, 3e3), np.array([2e3, 6e3, 1.5e4, 4e4]), []

    def retune(p):
        calls.append(p.copy())
        return retuned

    fit = fit_recording(begin, data.times, data.markers, start.information, workers=1, jerk_psd=psd, retune=retune)
    plain = fit_recording(begin, data.times, data.markers, start.information, workers=1, jerk_psd=psd)
    assert stages(len(data), retuned=True) == [len(data)] * 3 and stages(len(data)) == [len(data)] * 2
    assert stages(10_000, retuned=True) == stages(10_000) + [10_000] == [2_500] + [10_000] * 3
    assert len(calls) == 1 and not np.allclose(calls[0], begin.p)  # after the first stage moved p
    assert fit.jerk_psd is retuned and plain.jerk_psd is psd
    at = begin.with_params(fit.params)
    assert fit.log_likelihood == _run(at, data.times, data.markers, False, jerk_psd=retuned).likelihood
    assert fit.log_likelihood != _run(at, data.times, data.markers, False, jerk_psd=psd).likelihood


def test_after_the_retune_the_fit_steps_in_the_recordings_posterior_stds(finger, monkeypatch):
    """Where the first whole stage ends, the basis is re-scaled (`_recording_basis`): within the start's directions, each
    one posterior std of the whole recording's information with the start's as the prior (finer than the start's)."""
    truth = subject(finger)
    data, _ = simulate(finger, seconds=2.0, rate=480.0, noise=0.003, occlusion=0.1, seed=4, params=truth)
    start = calibrate(finger, data.markers, frames=100)
    begin = finger.with_params(start.params)
    directions, ratios = identified_directions(begin, start.information)
    before = directions / np.sqrt(1.0 + ratios)
    span = before @ before.T
    passes = _Passes(begin, data.times, data.markers, 1, 1, {})
    try:
        basis = _recording_basis(passes, begin.p, span)
    finally:
        passes.close()
    information = recording_information(begin, begin.p, data.times, data.markers)[0]
    assert 0 < basis.shape[1] <= before.shape[1]
    assert_close(span @ np.linalg.pinv(span) @ basis, basis, atol=1e-12)  # within the start's directions
    assert_close(basis.T @ (information + np.linalg.pinv(span)) @ basis, np.eye(basis.shape[1]), atol=1e-8)
    assert np.linalg.eigvalsh(span - basis @ basis.T).min() > -1e-15  # the posterior within the start's: narrower
    assert np.sum(basis**2) < 0.5 * np.sum(before**2)  # 960 frames tell more than the start's 100

    calls, retuned = [], []
    monkeypatch.setattr(recording, "_recording_basis", lambda *a: calls.append(a[1].copy()) or _recording_basis(*a))

    def fit(thorough_frames: int, retune: bool) -> None:
        monkeypatch.setattr(recording, "THOROUGH_FRAMES", thorough_frames)
        tune = (lambda p: retuned.append(p.copy()) or np.full(finger.nv, 3e3)) if retune else None
        fit_recording(begin, data.times, data.markers, start.information, workers=1, retune=tune)

    fit(len(data), retune=True)
    assert len(calls) == 1 and np.array_equal(calls[0], retuned[0])  # re-scaled once, where the densities were re-tuned
    fit(len(data) + 1, retune=True)  # a recording shorter than THOROUGH_FRAMES keeps the start's basis
    fit(len(data), retune=False)  # so does a refine's climb (no re-tune)
    assert len(calls) == 1 and len(retuned) == 2


@pytest.mark.parametrize("stage_gain, thorough_frames, extra", [(-np.inf, 960, recording.EXTRA_STAGES), (np.inf, 960, 0),
                                                                 (-np.inf, recording.THOROUGH_FRAMES, 0)])
def test_whole_stages_follow_while_the_last_one_still_gains(finger, monkeypatch, stage_gain, thorough_frames, extra):
    """A thorough climb (re-tuned, THOROUGH_FRAMES or more) runs up to EXTRA_STAGES more whole stages after its `stages`
    while the last one gained STAGE_GAIN (here: always, never); a shorter one, or one without a re-tune (a refine's),
    its stages only."""
    truth = subject(finger)
    data, _ = simulate(finger, seconds=2.0, rate=480.0, noise=0.003, occlusion=0.1, seed=4, params=truth)
    assert len(data) == 960 < recording.THOROUGH_FRAMES
    start = calibrate(finger, data.markers, frames=100)
    monkeypatch.setattr(recording, "STAGE_GAIN", stage_gain)
    monkeypatch.setattr(recording, "THOROUGH_FRAMES", thorough_frames)
    seen, plain = [], []
    begin = finger.with_params(start.params)
    fit_recording(begin, data.times, data.markers, start.information, workers=1,
                  progress=lambda what, done, total: seen.append(what), retune=lambda p: np.full(finger.nv, 3e3))
    fit_recording(begin, data.times, data.markers, start.information, workers=1, progress=lambda *a: plain.append(a[0]))
    assert recording.EXTRA_STAGES >= 1
    assert seen.count("refining on the recording") == len(stages(len(data), retuned=True)) + extra
    assert plain.count("refining on the recording") == len(stages(len(data)))  # a refine's climb: its stages only


def test_the_likelihoods_gradient_from_its_forward_differences_beats_the_whitened_innovations(finger):
    """`likelihood_gradient` near the maximum, in the recording's posterior stds: nearer the central-difference gradient
    of the held passes' likelihood than -J'e (whitened at p, S held), which misses S's change with p."""
    truth = subject(finger)
    data, _ = simulate(finger, seconds=2.0, rate=480.0, noise=0.003, occlusion=0.1, seed=4, params=truth)
    start = calibrate(finger, data.markers, frames=100)
    begin = finger.with_params(start.params)
    p = fit_recording(begin, data.times, data.markers, start.information, workers=1).params
    directions, ratios = identified_directions(begin, start.information)
    before = directions / np.sqrt(1.0 + ratios)
    passes = _Passes(begin, data.times, data.markers, 1, 2 * before.shape[1], {})
    try:
        basis = _recording_basis(passes, p, before @ before.T)
        held = passes.run(p, len(data)).used.copy()
        base = passes.run(p, len(data), held)
        whitening = _Whitening(base, data.markers)
        e = whitening.residuals(base.predicted)
        moved, likelihood = passes.held([p + DIFFERENCE_STEP * b for b in basis.T], len(data), held)
        jacobian = np.stack([(whitening.residuals(m) - e) / DIFFERENCE_STEP for m in moved], axis=1)
        h = 0.01
        up, down = (passes.held([p + s * h * b for b in basis.T], len(data), held)[1] for s in (1, -1))
    finally:
        passes.close()
    gradient = (up - down) / (2 * h)
    estimate = likelihood_gradient(likelihood - base.likelihood, jacobian)
    assert np.linalg.norm(estimate - gradient) < 0.75 * np.linalg.norm(-jacobian.T @ e - gradient)
    assert np.linalg.norm(estimate - gradient) < 0.4 * np.linalg.norm(gradient)


def test_the_fits_likelihood_counts_a_gated_marker_as_one_at_the_gate(finger):
    """Moving a marker across the gate changes the fit's likelihood continuously (the filter's own jumps ~6 nats)."""
    data, truth = simulate(finger, seconds=2.1, rate=480.0, noise=0.003, occlusion=0.1, seed=3)
    settled = _run(finger, data.times[:960], data.markers[:960], False)
    clean = truth.markers_clean[960] + 0.0

    def change(shift_m: float) -> tuple[bool, float, float]:
        trial, frame = copy.deepcopy(settled), clean.copy()
        frame[3, 1] += shift_m
        before, own = trial.likelihood, trial.log_likelihood
        trial.frame = 959  # the last row it keeps
        gated = bool(trial.step(float(data.times[960]), frame).gated[3])
        return gated, trial.likelihood - before, trial.log_likelihood - own

    inside, outside = 0.0, 0.05
    assert not change(inside)[0] and change(outside)[0]
    for _ in range(40):  # bisect to the gate
        middle = 0.5 * (inside + outside)
        inside, outside = (inside, middle) if change(middle)[0] else (middle, outside)
    (_, used, used_own), (_, gated, gated_own) = change(inside), change(outside)
    assert abs(gated - used) < 1.0
    assert used_own - gated_own > 3.0  # the filter's own log-likelihood jumps there


def test_whitening_is_each_frames_innovation_over_the_cholesky_root_of_its_s(finger):
    """`_Whitening` (frames grouped by their marker count, batched) against a frame-by-frame computation from the run's
    own P, H and R: of the run's predictions, each frame's squared norm the filter's NIS; of other predictions too."""
    data, _ = simulate(finger, seconds=1.0, rate=240.0, noise=0.003, occlusion=0.2, seed=4)
    run = _run(finger, data.times, data.markers, True)
    whitening = _Whitening(run, data.markers)
    filtered = JerkEKF(finger)
    nis = np.array([filtered.step(t, frame).nis for t, frame in data])
    other = run.predicted + np.random.default_rng(5).normal(0.0, 0.002, run.predicted.shape)
    frames, direct, direct_other = [], [], []
    for k in range(len(data)):
        used = np.flatnonzero(run.used[k])
        if used.size == 0:
            continue
        h = run.jacobians[k, used].reshape(-1, finger.nv)
        root = np.linalg.cholesky(h @ run.p_qq[k] @ h.T + np.diag(np.repeat(run.variance[used], 3)))
        frames.append(k)
        for predicted, out in ((run.predicted, direct), (other, direct_other)):
            out.append(scipy.linalg.solve_triangular(root, (data.markers[k, used] - predicted[k, used]).ravel(), lower=True))
    assert len(np.unique([len(d) for d in direct])) >= 3  # frames with different marker counts: several groups
    assert_close(whitening.residuals(run.predicted), np.concatenate(direct), atol=1e-12)
    assert_close(whitening.residuals(other), np.concatenate(direct_other), atol=1e-12)
    assert_close([d @ d for d in direct], nis[frames], atol=1e-9)
    assert whitening.size == 3 * int(run.used.sum())
