"""The parameters' posterior (posterior.py): the reported std against the estimates' spread over noise draws, against
the dense normal matrix of every row; a parameter on its bound flagged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.posterior import _at_bound, _posterior
from artic_est.calibration.problem import _Problem
from artic_est.calibration.subjects import perturbed_subject

from conftest import CHAIN_FLOATING, INDEX_FINGER, assert_close
from subjects import NOISE_M, recording

JACOBIAN_STEP = 1e-6


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_spread_over_seeds_matches_reported_std(finger):
    """30 noise draws on the same 20 poses: the estimates' spread against the reported uncertainty.

    The posterior std includes the prior; with the truth fixed, the estimates spread by the
    frequentist sqrt(diag(C I C)) (C the posterior covariance, I the data's information, both
    reported), smaller where the prior still counts. That is checked within a factor 1.6, and the
    posterior std is never overconfident by more than 1.5. Prior-decided parameters are excluded:
    their estimates stay at the prior, there is no spread to compare.
    """
    rng = np.random.default_rng(10)
    truth = perturbed_subject(finger, rng)
    _, clean = recording(finger, truth, 20, rng)
    frames = np.arange(20)
    runs = [calibrate(finger, clean + np.random.default_rng(1000 + s).normal(0.0, NOISE_M, clean.shape), frames=frames) for s in range(30)]
    estimates = np.array([r.params for r in runs])
    posterior = np.sqrt(np.mean([r.std**2 for r in runs], axis=0))
    frequentist = np.sqrt(np.mean([np.diag(r.covariance @ r.information @ r.covariance) for r in runs], axis=0))
    prior_decided = np.any([r.prior_decided for r in runs], axis=0)
    checked = (finger.params.std > 0) & ~prior_decided
    assert checked.sum() >= 20 and np.all(checked[finger.params.segments]), "both phalanx lengths are told by 20 frames"
    spread = estimates.std(axis=0, ddof=1)
    names = np.array(finger.params.names)
    ratio = spread[checked] / frequentist[checked]
    # measured 0.82-1.51 (the middle and distal offsets highest); a 30-draw std is itself uncertain by ~13 %
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), dict(zip(names[checked], np.round(ratio, 2)))
    ratio = spread[checked] / posterior[checked]
    assert np.all(ratio < 1.5), dict(zip(names[checked], np.round(ratio, 2)))


@pytest.mark.parametrize("path", [INDEX_FINGER, CHAIN_FLOATING], ids=["index_finger", "chain_floating"])
def test_posterior_is_the_inverse_normal_matrix_of_every_row_by_finite_differences(path):
    """`_posterior` (Schur complement over the poses) against the dense J'J of every row by central differences:
    the covariance its p block's inverse, the information the data rows' Schur complement, each pose's variance
    given p its frame's own block's inverse; a held parameter (the last marker's offset) gets zeros."""
    config = MarkerModel.from_yaml(path).config
    model = MarkerModel(dataclasses.replace(config, markers=config.markers[:-1] + (dataclasses.replace(config.markers[-1], std=0.0),)))
    rng = np.random.default_rng(5)
    qs, clean = recording(model, perturbed_subject(model, rng), 6, rng, margin=0.2)
    markers = clean + rng.normal(0.0, NOISE_M, clean.shape)
    markers[2, 1] = np.nan
    free = np.flatnonzero(model.params.std > 0)
    problem = _Problem(model.with_params(model.p), markers, qs, free)  # poses inside the limits
    x = problem.x0()
    information, covariance, pose_var = _posterior(problem, x)
    jac = np.stack([(problem.residuals(x + JACOBIAN_STEP * e) - problem.residuals(x - JACOBIAN_STEP * e)) / (2 * JACOBIAN_STEP)
                    for e in np.eye(problem.n_x)], axis=1)  # fmt: skip
    n_v, data = problem.n_v, jac[: problem.n_rows - free.size]  # the data rows: markers and couplings, not the priors
    assert_close(covariance[np.ix_(free, free)], np.linalg.inv(jac.T @ jac)[n_v:, n_v:], atol=1e-8 * np.abs(covariance).max())
    normal = data.T @ data
    schur = normal[n_v:, n_v:] - normal[n_v:, :n_v] @ np.linalg.solve(normal[:n_v, :n_v], normal[:n_v, n_v:])
    assert_close(information[np.ix_(free, free)], schur, atol=1e-8 * np.abs(schur).max())
    blocks = [normal[i * problem.nv : (i + 1) * problem.nv, i * problem.nv : (i + 1) * problem.nv] for i in range(problem.n_frames)]
    assert_close(pose_var, [np.diag(np.linalg.inv(b)) for b in blocks], atol=1e-8 * pose_var.max())
    held = model.params.std == 0
    assert held.sum() == 3 and not covariance[held].any() and not information[held].any()


def test_a_parameter_on_its_bound_is_flagged_with_a_warning_naming_it(finger):
    prm = finger.params
    free = np.flatnonzero(prm.std > 0)
    p_hat = finger.p.copy()
    pip, dip = prm.index("pip_flex.length"), prm.index("dip_flex.length")
    p_hat[pip] = prm.lower[pip]
    p_hat[dip] = prm.upper[dip] - 1e-3 * (prm.upper[dip] - prm.lower[dip])  # near, not on it
    at_bound, warnings = _at_bound(prm, free, p_hat)
    assert np.flatnonzero(at_bound).tolist() == [pip]
    assert len(warnings) == 1 and "'pip_flex.length' ends on its bound" in warnings[0] and "widen min/max" in warnings[0]
    p_hat[dip] = prm.upper[dip]
    assert np.flatnonzero(_at_bound(prm, free, p_hat)[0]).tolist() == [pip, dip]
    assert not _at_bound(prm, free[free != pip], p_hat)[0][pip]  # a held parameter is never flagged
