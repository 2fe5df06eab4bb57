"""The calibration's uncertainty in the filter: ParameterEKF (consider / refine), the calibrated YAML's covariance."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.identifiability import DEFAULT_THRESHOLD, frame_information, told_part
from artic_est.calibration.recording import fit_recording
from artic_est.calibration.recording_passes import _run
from artic_est.errors import CalibrationError, ConfigError
from artic_est.files.angles import write_calibrated_yaml
from artic_est.kernels import jerk_transition
from artic_est.sources import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.parameter_ekf import ParameterEKF
from artic_est.tracking.recording import track_recording, tracking_errors, tune_jerk_psd

from conftest import INDEX_FINGER, ROOT, assert_close

HAND_COUPLED = ROOT / "plugins" / "hand" / "glove_coupled.yaml"  # a floating base, soft couplings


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


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module")
def scenario(finger):
    """Calibrated from 200 frames of one recording; a different recording to track, with its truth."""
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


def test_consider_filter_with_a_known_model_is_the_plain_filter(finger):
    """Parameters known to 1 nm: the dense [q | p] update equals the plain filter's information-form one."""
    data, _ = simulate(finger, seconds=1.0, rate=480.0, noise=0.003, occlusion=0.2, outliers=0.01, seed=4)
    plain = JerkEKF(finger)
    known = ParameterEKF(finger, covariance=1e-18 * np.eye(len(finger.p)))
    for t, frame in zip(data.times, data.markers):
        a, b = plain.step(t, frame), known.step(t, frame)
        assert_close(b.q, a.q, atol=1e-6)
        assert_close(b.q_std, a.q_std, atol=1e-6, rtol=1e-4)
        assert_close(b.q_cov, a.q_cov, atol=1e-10, rtol=1e-4)
        assert np.array_equal(a.used, b.used) and np.array_equal(a.gated, b.gated)


def dense_covariance(model: MarkerModel, held: tuple[int, ...] = ()) -> np.ndarray:
    """A dense positive definite covariance (P, P) of the model's parameters, a tenth of their prior std (as calibrated), `held` ones 0."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(len(model.p),) * 2)
    scale = np.diag(0.1 * model.params.std)
    cov = scale @ (a @ a.T / len(model.p) + 0.5 * np.eye(len(model.p))) @ scale
    cov[list(held)], cov[:, list(held)] = 0.0, 0.0
    return cov


def schmidt_step(ekf: ParameterEKF, t: float, frame: np.ndarray) -> dict:
    """The filter's step from the equations, on the whole state z = [q, qd, qdd | p_free] (dense matrices).

    Predict: z <- A z, P <- A P A' + Q (A = [[F, 0], [0, I]]). Gate marker i on r_i' (H_i P H_i' + σ² I)⁻¹ r_i,
    H_i = [dh/dq, 0, 0, dh/dp]. Update with the rest and the couplings: S = H P H' + R, K = P H' S⁻¹, its p rows
    0 unless refining (Schmidt), P <- (I - K H) P (I - K H)' + K R K' (Joseph: right for any gain).
    """
    model, nv, nf = ekf.model, ekf.nv, len(ekf.free)
    f, qn = jerk_transition(t - ekf.time)
    a = np.eye(3 * nv + nf)
    a[: 3 * nv, : 3 * nv] = np.kron(f, np.eye(nv))
    p = a @ np.block([[ekf.cov, ekf.cross], [ekf.cross.T, ekf.p_cov]]) @ a.T
    p[: 3 * nv, : 3 * nv] += np.kron(qn, np.diag(ekf.psd))
    motion = a[: 3 * nv, : 3 * nv] @ np.r_[np.zeros(nv), ekf.va]
    q = model.integrate(ekf.q, motion[:nv])
    positions, jac = model.kinematics(q)
    h = np.zeros((model.n_markers, 3, 3 * nv + nf))
    h[:, :, :nv], h[:, :, 3 * nv :] = jac, model.param_jacobian(positions)[:, :, ekf.free]
    residual = frame - positions
    visible = ~np.isnan(frame).any(axis=1)
    d2 = np.full(model.n_markers, np.inf)
    for i in np.flatnonzero(visible):
        d2[i] = residual[i] @ np.linalg.solve(h[i] @ p @ h[i].T + ekf.variance[i] * np.eye(3), residual[i])
    used = d2 <= ekf.gate
    coupling = np.zeros((len(ekf._coupling), 3 * nv + nf))
    coupling[:, :nv] = ekf._coupling
    hu = np.vstack([h[used].reshape(-1, 3 * nv + nf), coupling])
    r = np.r_[residual[used].reshape(-1), -(ekf._coupling @ model.difference(model.neutral(), q))]
    noise = np.diag(np.r_[np.repeat(ekf.variance[used], 3), ekf._coupling_variance])
    s = hu @ p @ hu.T + noise
    k = p @ hu.T @ np.linalg.inv(s)
    if not ekf.refine:
        k[3 * nv :] = 0.0
    dz = k @ r
    i_kh = np.eye(len(p)) - k @ hu
    p = i_kh @ p @ i_kh.T + k @ noise @ k.T
    params = model.p.copy()
    params[ekf.free] += dz[3 * nv :]
    nis = r @ np.linalg.solve(s, r)
    return {
        "q": model.integrate(q, dz[:nv]), "va": motion[nv:] + dz[nv : 3 * nv], "cov": p[: 3 * nv, : 3 * nv],
        "cross": p[: 3 * nv, 3 * nv :], "p_cov": p[3 * nv :, 3 * nv :], "params": params, "used": used,
        "gated": visible & ~used, "nis": nis, "log_likelihood": -0.5 * (nis + np.linalg.slogdet(s)[1] + len(r) * np.log(2 * np.pi)),
    }


@pytest.mark.parametrize("refine", [False, True], ids=["consider", "refine"])
@pytest.mark.parametrize("path, held", [(INDEX_FINGER, (2, 7, 20)), (HAND_COUPLED, ())], ids=["finger", "coupled_hand"])
def test_the_compiled_update_is_the_schmidt_and_augmented_equations(path, held, refine):
    """ParameterEKF's steps (compiled kernels) against the equations written densely, with a marker missing and one gated.

    The index finger has a fixed base (its pose among the parameters) and three held parameters;
    the hand a floating base and soft couplings.
    """
    model = MarkerModel.from_yaml(path)
    data, _ = simulate(model, seconds=0.3, rate=480.0, noise=0.003, seed=7)
    ekf = ParameterEKF(model, covariance=dense_covariance(model, held), refine=refine)
    for t, frame in zip(data.times[:100], data.markers[:100]):
        ekf.step(t, frame)
    seen_gated = False
    for k in range(100, 105):
        t, frame = data.times[k], data.markers[k].copy()
        frame[k % 3] = np.nan
        frame[3, 0] += 0.08 * (k % 2)  # 8 cm off every other frame
        assert not ekf.restarts_at(t)
        expected, before = schmidt_step(ekf, t, frame), ekf.log_likelihood
        estimate = ekf.step(t, frame)
        assert np.array_equal(estimate.used, expected["used"]) and np.array_equal(estimate.gated, expected["gated"])
        seen_gated |= bool(estimate.gated.any())
        for name, value in (("q", estimate.q), ("va", ekf.va), ("cov", ekf.cov), ("cross", ekf.cross), ("p_cov", ekf.p_cov)):
            assert_close(value, expected[name], atol=1e-9 * np.abs(expected[name]).max())
        assert_close(estimate.q_std, np.sqrt(np.diag(expected["cov"])[: ekf.nv]), rtol=1e-9)
        assert_close(ekf.params, expected["params"], atol=1e-12)
        assert_close(ekf.params_std[ekf.free], np.sqrt(np.diag(expected["p_cov"])), rtol=1e-9)
        assert_close([estimate.nis, ekf.log_likelihood - before], [expected["nis"], expected["log_likelihood"]], rtol=1e-9)
    assert seen_gated


@pytest.mark.parametrize("refine", [False, True], ids=["consider", "refine"])
def test_every_parameter_held_is_the_plain_filter(finger, refine):
    """A zero covariance holds every parameter (an empty p block, restarts included): the plain filter's steps."""
    data, _ = simulate(finger, seconds=0.3, rate=480.0, noise=0.003, occlusion=0.2, seed=1)
    plain, held = JerkEKF(finger), ParameterEKF(finger, covariance=np.zeros((len(finger.p),) * 2), refine=refine)
    for t, frame in zip(data.times, data.markers):
        a, b = plain.step(t, frame), held.step(t, frame)
        assert_close(b.q, a.q, atol=1e-12)
        assert_close(b.q_std, a.q_std, atol=1e-12)
    assert_close(held.log_likelihood, plain.log_likelihood, rtol=1e-12)


def test_an_unobserved_joint_keeps_its_correlations_with_the_parameters_within_its_range(finger):
    """The range cap scales a coordinate's rows of P_xx and C together: its correlations with p stay, its std stops at the cap."""
    data, _ = simulate(finger, seconds=0.2, rate=480.0, noise=0.003, seed=8)
    ekf = ParameterEKF(finger, covariance=dense_covariance(finger))
    for t, frame in zip(data.times, data.markers):
        ekf.step(t, frame)
    far = copy.deepcopy(ekf)
    far._predict_to(ekf.time + 2.0)  # 2 s unseen: the finger's q variances pass (range / 2)²
    free = copy.deepcopy(ekf)
    free._cap = np.full(ekf.nv, np.inf)
    free._predict_to(ekf.time + 2.0)
    capped = np.flatnonzero(np.diag(free.cov)[: ekf.nv] > far._cap)
    assert capped.size
    assert_close(np.diag(far.cov)[capped], far._cap[capped], rtol=1e-12)
    std_far, std_free = np.sqrt(np.diag(far.cov)), np.sqrt(np.diag(free.cov))
    assert_close(far.cross / std_far[:, None], free.cross / std_free[:, None], atol=1e-12)
    assert_close(far.cov / np.outer(std_far, std_far), free.cov / np.outer(std_free, std_free), atol=1e-12)


def test_the_consider_filters_q_covariance_is_the_q_block_of_its_state(scenario):
    """Estimate.q_cov of the ParameterEKF: the [q] block of the augmented covariance, at the restart by IK too."""
    _, result, trial, _ = scenario
    ekf = ParameterEKF(result.model)
    nv = result.model.nv
    for t, frame in zip(trial.times[:50], trial.markers[:50]):
        estimate = ekf.step(t, frame)
        assert_close(estimate.q_cov, ekf.cov[:nv, :nv], atol=0.0)
        assert_close(np.sqrt(np.diag(estimate.q_cov)), estimate.q_std, rtol=1e-12)


def test_the_filter_does_not_change_the_callers_model(scenario):
    _, result, trial, _ = scenario
    before = result.model.p.copy()
    ekf = ParameterEKF(result.model, refine=True)
    for t, frame in zip(trial.times[:200], trial.markers[:200]):
        ekf.step(t, frame)
    assert_close(result.model.p, before, atol=0.0)
    assert np.max(np.abs(ekf.params - before)) > 1e-5  # its own copy moved


def test_consider_widens_the_stds_towards_the_calibrations_error(scenario):
    """Carrying the calibration's covariance: more coverage than the filter that takes the model as exact.

    (Measured here: the plain filter's 2σ coverage falls to ~0.5 on some joint; carried, the
    coverage rises but not yet to 0.85 on every joint: see README "The calibration's uncertainty in the filter".)
    """
    _, result, trial, trial_truth = scenario
    _, plain = score(result.model, trial, trial_truth, consider=False)
    _, carried = score(result.model, trial, trial_truth, consider=True)
    assert plain.min() < 0.85  # the calibration's error as a bias the filter's σ leaves out
    assert carried.mean() > plain.mean() + 0.05


def test_refine_keeps_a_right_model_right(finger):
    """The quick-start case (the config is the subject): calibrated from 200 frames of one recording,
    refined and tracked on another, within 1.75x the true model's RMSE, 2σ coverage >= 0.85."""
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=21)
    result = calibrate(finger, rom.markers, frames=200)
    trial, truth = simulate(finger, seconds=8.0, rate=480.0, noise=0.003, occlusion=0.1, seed=22)
    ideal, _ = score(finger, trial, truth)
    refined, coverage = score(result.model, trial, truth, refine=True)
    assert np.all(refined <= 1.75 * ideal + np.radians(0.2)), np.degrees([refined, ideal])  # measured 1.0-1.6x
    assert coverage.min() >= 0.85


def test_calibration_reports_its_starting_values_and_the_markers_noise(finger):
    truth = subject(finger)
    noise = np.array([0.002, 0.002, 0.004, 0.004, 0.002, 0.004, 0.003])
    data, _ = simulate(finger, seconds=4.0, rate=480.0, noise=0.0, seed=5, params=truth)
    rng = np.random.default_rng(6)
    markers = data.markers + rng.normal(0.0, 1.0, data.markers.shape) * noise[None, :, None]
    result = calibrate(finger, markers, frames=200)
    assert_close(result.initial, finger.p, atol=0.0)  # not the calibrated values
    assert np.max(np.abs(result.params - result.initial)) > 1e-3
    assert_close(result.marker_std_m, noise, rtol=0.35)  # measured within 6-31 %
    assert_close(result.model.marker_std, np.maximum(result.marker_std_m, 0.5 * 0.003), rtol=1e-12)


def test_covariance_keeps_only_what_the_markers_tell(scenario):
    """The index finger's two prior-decided directions carry no variance into the filter."""
    _, result, _, _ = scenario
    cov = result.model.param_covariance
    eigenvalues = np.linalg.eigvalsh(cov)
    assert np.sum(eigenvalues < 1e-12 * eigenvalues.max()) == 2
    assert np.min(eigenvalues) > -1e-12 * eigenvalues.max()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["covariance"][0].__setitem__(1, c["covariance"][0][1] + 1e-3), "not symmetric"),
        (lambda c: c["covariance"].__setitem__(0, [-1.0] + c["covariance"][0][1:]), "not positive semi-definite"),
        (lambda c: c["covariance"].pop(), "list of rows"),
        (lambda c: c["parameter_names"].__setitem__(0, "pip_flex.lenght"), "not a parameter of this model"),
        (lambda c: c.pop("parameter_names"), "calibration.parameter_names"),
    ],
    ids=["asymmetric", "indefinite", "wrong shape", "unknown name", "no names"],
)
def test_a_bad_covariance_is_refused_in_one_line(scenario, finger, tmp_path, edit, message):
    _, result, _, _ = scenario
    path = tmp_path / "calib.yaml"
    write_calibrated_yaml(path, result, finger.config)
    data = yaml.safe_load(path.read_text())
    edit(data["calibration"])
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        MarkerModel.from_yaml(path)
    text = str(err.value)
    assert message in text and str(path) in text and "\n" not in text


def test_whole_recording_calibration_is_near_its_floor(finger):
    """frames="all" with times: the filter-likelihood fit of every frame, started from the joint solve on 200.

    Every identifiable length and offset within 2.5x (measured 2.3x, the proximal markers along the
    finger; the rest <= 1.1x) the per-frame Cramér-Rao floor of all the frames."""
    truth = subject(finger)
    data, truth_run = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=1, params=truth)
    whole = calibrate(finger, data.markers, frames="all", times=data.times)
    assert whole.recording_frames == len(data)
    k = slice(finger.params.segments.start, None)  # lengths and offsets: the same parametrisation in both
    free = np.flatnonzero(finger.params.std > 0)
    seen = ~np.isnan(data.markers).any(axis=2)
    information = frame_information(finger.with_params(truth), truth, truth_run.q[: len(data)], seen)[np.ix_(free, free)]
    floor = np.zeros(len(truth))
    floor[free] = np.sqrt(np.diag(np.linalg.inv(information + np.diag(1.0 / finger.params.std[free] ** 2))))
    identifiable = [i for i in range(k.start, len(truth)) if not whole.prior_decided[i]]
    ratio = np.abs(whole.params - truth)[identifiable] / floor[identifiable]
    assert ratio.max() <= 2.5, dict(zip(np.array(finger.params.names)[identifiable], ratio.round(2)))


def test_whole_recording_needs_increasing_times(finger):
    data, _ = simulate(finger, seconds=0.5, rate=100.0, seed=2)
    with pytest.raises(CalibrationError, match="times"):
        calibrate(finger, data.markers, frames="all", times=data.times[::-1])


def test_whole_recording_calibration_keeps_the_configs_conventions(finger):
    """Along the directions the data leave to the priors (where the zero pose puts a lone marker) the input's values stay.

    The joint solve that starts the fit drifts there (the distal marker turned 17° about its joint in
    one measured case: a 16° DIP bias); the start takes only its told part."""
    truth = subject(finger)
    data, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=1, params=truth)
    whole = calibrate(finger, data.markers, frames="all", times=data.times)
    std = finger.params.std
    free = std > 0
    ratios, vectors = np.linalg.eigh(std[free, None] * whole.information[np.ix_(free, free)] * std[None, free])
    conventions = vectors[:, ratios < DEFAULT_THRESHOLD]
    assert conventions.shape[1] >= 1
    moved = ((whole.params - finger.p)[free] / std[free]) @ conventions  # in prior stds
    assert np.abs(moved).max() < 0.05, moved.round(3)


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


def test_refine_on_the_tracked_recording_rescues_a_20_frame_calibration(finger):
    """20 frames calibrate a subject 12 % off only roughly (here 2-6x the true model's RMSE); `track --refine`
    (the filter-likelihood fit on the tracked recording, the calibration's posterior its prior) brings
    every joint near the true model's accuracy with an honest σ (the benchmark, on 20 s: 1.0-1.3x)."""
    truth = subject(finger)
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=31, params=truth)
    result = calibrate(finger, rom.markers, frames=20)
    trial, trial_truth = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=32, params=truth)
    ideal, _ = score(finger.with_params(truth), trial, trial_truth)
    rough, _ = score(result.model, trial, trial_truth)
    refined, coverage = score(result.model, trial, trial_truth, refine=True)
    assert np.max(rough / ideal) > 2.0  # what 20 frames leave (measured 1.9-5.5x)
    assert np.all(refined <= 2.0 * ideal + np.radians(0.2)), np.degrees([refined, ideal, rough])  # measured 1.0-1.8x on 6 s
    assert np.all(refined <= 0.6 * rough), np.degrees([refined, rough])
    assert np.all((coverage >= 0.8) & (coverage <= 0.995)), coverage  # measured 0.83-0.92 on 6 s
