"""ParameterEKF, the model's parameters in the state: its compiled steps against the Schmidt (consider) and augmented
(refine) equations, the plain filter when the parameters are known, the range cap, the caller's model left alone."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.kernels import jerk_transition
from artic_est.sources import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.parameter_ekf import ParameterEKF

from conftest import INDEX_FINGER, ROOT, assert_close

HAND_COUPLED = ROOT / "plugins" / "hand" / "glove_coupled.yaml"  # a floating base, soft couplings



@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.fixture(scope="module")
def calibrated(finger):
    """Calibrated from 200 frames of one recording (the model carries the calibration's covariance); another recording to track."""
    rom, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=11)
    result = calibrate(finger, rom.markers, frames=200)
    trial, _ = simulate(finger, seconds=6.0, rate=480.0, noise=0.003, occlusion=0.1, seed=12)
    return result, trial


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


def test_the_consider_filters_q_covariance_is_the_q_block_of_its_state(calibrated):
    """Estimate.q_cov of the ParameterEKF: the [q] block of the augmented covariance, at the restart by IK too."""
    result, trial = calibrated
    ekf = ParameterEKF(result.model)
    nv = result.model.nv
    for t, frame in zip(trial.times[:50], trial.markers[:50]):
        estimate = ekf.step(t, frame)
        assert_close(estimate.q_cov, ekf.cov[:nv, :nv], atol=0.0)
        assert_close(np.sqrt(np.diag(estimate.q_cov)), estimate.q_std, rtol=1e-12)


def test_the_filter_does_not_change_the_callers_model(calibrated):
    result, trial = calibrated
    before = result.model.p.copy()
    ekf = ParameterEKF(result.model, refine=True)
    for t, frame in zip(trial.times[:200], trial.markers[:200]):
        ekf.step(t, frame)
    assert_close(result.model.p, before, atol=0.0)
    assert np.max(np.abs(ekf.params - before)) > 1e-5  # its own copy moved
