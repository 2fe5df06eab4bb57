"""Batched pose fits for calibration (poses.py): known poses, the cost they report, limits, weights, frame selection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from artic_est.body.ik import solve_ik
from artic_est.body.model import MarkerModel
from artic_est.calibration.poses import (
    Couplings,
    farthest_point_sampling,
    fit_poses,
    integrate_poses,
    limited_joints,
    marker_positions,
    min_visible_markers,
    pose_features,
    seed_poses,
    select_frames,
)
from artic_est.config import CouplingConfig
from artic_est.tracking.ekf import coupling_rows

from conftest import CHAIN, CHAIN_FLOATING, assert_close

POSE_TOL = 1e-6  # inf-norm of q ⊖ q_true [rad] or [m] from noise-free frames (the fit stops at a 1e-6 gain)
NOISE_M = 0.002


def random_poses(model: MarkerModel, n: int, rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    """n configurations (n, nq) inside the limits; a floating base moved ~5 cm and turned ~0.5 rad off its prior."""
    qs = np.array([model.random_configuration(rng, margin) for _ in range(n)])
    if model.floating:
        qs = np.array([model.integrate(q, np.r_[rng.normal(0.0, 0.05, 3), rng.normal(0.0, 0.5, 3), np.zeros(model.nv - 6)]) for q in qs])
    return qs


def weights(model: MarkerModel, frames: np.ndarray) -> np.ndarray:
    """fit_poses' weight (B, M): 1 / σ where seen, 0 where missing."""
    return np.where(np.isnan(frames).any(axis=2), 0.0, 1.0 / model.marker_std)


def marker_cost(model: MarkerModel, q: np.ndarray, frame: np.ndarray) -> float:
    """1/2 Σ over the seen markers of |model marker - measured|² / σ²."""
    r = (model.positions(q) - frame) / model.marker_std[:, None]
    return 0.5 * float(np.nansum(r**2))


def test_seed_poses_recover_known_poses_from_noise_free_frames(model_path):
    model = MarkerModel.from_yaml(model_path)
    qs = random_poses(model, 6, np.random.default_rng(0))
    fitted = seed_poses(model, marker_positions(model, qs))
    assert fitted.shape == qs.shape
    assert max(np.abs(model.difference(a, b)).max() for a, b in zip(qs, fitted)) < POSE_TOL


def test_fit_poses_reports_its_cost_and_fits_no_worse_than_solve_ik(model_path):
    """The batched twin of solve_ik on noisy frames (one marker missing): the cost it returns is the
    weighted marker cost of the poses it returns, and none is above solve_ik's for the same frame."""
    model = MarkerModel.from_yaml(model_path)
    rng = np.random.default_rng(1)
    frames = marker_positions(model, random_poses(model, 6, rng)) + rng.normal(0.0, NOISE_M, (6, model.n_markers, 3))
    frames[0, 1] = np.nan
    q0 = seed_poses(model, frames, iterations=0)  # no iteration: its start, the zero pose (a floating base aligned)
    fitted, cost = fit_poses(model, Couplings(model), frames, weights(model, frames), q0, 30)
    assert_close(cost, [marker_cost(model, q, f) for q, f in zip(fitted, frames)], atol=1e-9)
    ik_cost = np.array([marker_cost(model, solve_ik(model, f).q, f) for f in frames])
    assert np.all(cost <= ik_cost + 1e-6), cost - ik_cost


def test_fit_poses_cost_counts_the_couplings():
    """A continuous joint coupled to a revolute one: each pose's cost adds 1/2 ((q_cont - ratio q_rev) / std)²."""
    plain = MarkerModel.from_yaml(CHAIN)
    coupling = CouplingConfig("j_cont", "j_rev", -0.5, 0.05)
    model = MarkerModel(dataclasses.replace(plain.config, couplings=(coupling,)))
    rng = np.random.default_rng(2)
    frames = marker_positions(model, random_poses(model, 5, rng)) + rng.normal(0.0, NOISE_M, (5, model.n_markers, 3))
    q0 = np.tile(model.neutral(), (5, 1))

    def gap(qs: np.ndarray) -> np.ndarray:
        values = np.array([model.joint_values(q) for q in qs])
        return values[:, model.joint_names.index("j_cont")] - coupling.ratio * values[:, model.joint_names.index("j_rev")]

    fitted, cost = fit_poses(model, Couplings(model), frames, weights(model, frames), q0, 30)
    assert len(Couplings(model)) == 1
    assert_close(cost, [marker_cost(model, q, f) for q, f in zip(fitted, frames)] + 0.5 * (gap(fitted) / coupling.std) ** 2, atol=1e-9)
    free, _ = fit_poses(plain, Couplings(plain), frames, weights(model, frames), q0, 30)
    assert np.mean(np.abs(gap(fitted))) < np.mean(np.abs(gap(free)))  # the coupling pulls the poses towards it


def test_fit_poses_holds_a_joint_on_the_limit_its_markers_lie_beyond():
    model = MarkerModel.from_plugin("index_finger")
    q_true = model.neutral()
    k = model.joint_tangent_index("pip_flex")
    q_true[k] = model.upper[k] + 0.3
    frames = model.positions(q_true)[None]
    fitted, _ = fit_poses(model, Couplings(model), frames, weights(model, frames), model.neutral()[None], 50)
    assert fitted[0, k] == model.upper[k]
    assert np.all(fitted >= model.lower) and np.all(fitted <= model.upper)


def test_a_marker_of_weight_zero_does_not_count():
    model = MarkerModel.from_plugin("index_finger")
    rng = np.random.default_rng(3)
    frames = marker_positions(model, random_poses(model, 3, rng)) + rng.normal(0.0, NOISE_M, (3, model.n_markers, 3))
    weight = weights(model, frames)
    weight[:, 3] = 0.0
    thrown = frames.copy()
    thrown[:, 3] += 0.05  # m4 thrown 5 cm in every frame
    q0 = np.tile(model.neutral(), (3, 1))
    reference, reference_cost = fit_poses(model, Couplings(model), frames, weight, q0, 30)
    fitted, cost = fit_poses(model, Couplings(model), thrown, weight, q0, 30)
    assert_close(fitted, reference, atol=0.0)
    assert_close(cost, reference_cost, atol=0.0)


def test_integrate_poses_and_marker_positions_are_the_per_pose_operations(model_path):
    model = MarkerModel.from_yaml(model_path)
    rng = np.random.default_rng(4)
    qs = random_poses(model, 4, rng)
    vs = rng.normal(0.0, 0.1, (4, model.nv))
    assert_close(integrate_poses(model, qs, vs), [model.integrate(q, v) for q, v in zip(qs, vs)], atol=1e-15)
    assert_close(marker_positions(model, qs), [model.positions(q) for q in qs], atol=0.0)


def test_limited_joints_are_the_bounded_one_coordinate_joints():
    """The chain: the revolute and prismatic joints, not the continuous one; a floating base shifts the indices."""
    for path, offset_q, offset_v in ((CHAIN, 0, 0), (CHAIN_FLOATING, 7, 6)):
        model = MarkerModel.from_yaml(path)
        q_index, v_index = limited_joints(model)
        assert q_index.tolist() == [offset_q + 0, offset_q + 1] and v_index.tolist() == [offset_v + 0, offset_v + 1]
        assert [model.tangent_names[v] for v in v_index] == ["j_rev", "j_pri"]
        assert np.all(np.isfinite(model.lower[q_index])) and np.all(np.isfinite(model.upper[q_index]))


def test_min_visible_markers_give_more_coordinates_than_unknowns(model_path):
    model = MarkerModel.from_yaml(model_path)
    k = min_visible_markers(model)
    assert 3 * k > model.nv
    assert 3 * (k - 1) <= model.nv or (model.floating and k == 3)  # the fewest such


def test_pose_features_ignore_a_floating_base():
    model = MarkerModel.from_yaml(CHAIN_FLOATING)
    qs = random_poses(model, 2, np.random.default_rng(5))
    moved = qs.copy()
    moved[:, :7] = random_poses(model, 2, np.random.default_rng(6))[:, :7]  # the same joints, the base elsewhere
    before = moved.copy()
    assert_close(pose_features(model, moved), pose_features(model, qs), atol=1e-12)
    assert_close(moved, before, atol=0.0)  # the caller's poses keep their base
    assert not np.allclose(pose_features(model, qs[::-1]), pose_features(model, qs))  # the joints do count


def test_farthest_point_sampling_of_as_many_as_there_are_rows_takes_each_once():
    features = np.random.default_rng(7).normal(size=(9, 4))
    assert farthest_point_sampling(features, 9).tolist() == list(range(9))
    assert farthest_point_sampling(features, 20).tolist() == list(range(9))


def test_select_frames_takes_frames_seeing_fewer_markers_only_when_too_few_see_all():
    """8 of 30 frames see all 7 markers, the rest miss m1 (on the fixed metacarpal: it tells no pose)."""
    model = MarkerModel.from_plugin("index_finger")
    qs = random_poses(model, 30, np.random.default_rng(8))
    markers = marker_positions(model, qs)
    complete = np.arange(0, 30, 4)[:8]
    markers[np.setdiff1d(np.arange(30), complete), 0] = np.nan
    calls = []
    frames, fitted = select_frames(model, markers, n=5, progress=lambda *call: calls.append(call))
    assert len(frames) == 5 and set(frames) <= set(complete)
    assert calls == [("seeding poses", 0, 1), ("seeding poses", 1, 1)]
    assert max(np.abs(model.difference(qs[f], q)).max() for f, q in zip(frames, fitted)) < POSE_TOL
    frames, fitted = select_frames(model, markers, n=12)
    assert len(frames) == 12 and not set(frames) <= set(complete) and np.all(np.diff(frames) > 0)
    assert max(np.abs(model.difference(qs[f], q)).max() for f, q in zip(frames, fitted)) < POSE_TOL


@pytest.mark.parametrize("n", [30, 40])
def test_select_frames_takes_every_frame_when_asked_for_as_many(n):
    model = MarkerModel.from_yaml(CHAIN)
    qs = random_poses(model, 30, np.random.default_rng(9))
    frames, fitted = select_frames(model, marker_positions(model, qs), n=n)
    assert frames.tolist() == list(range(30)) and fitted.shape == qs.shape


def test_coupling_residuals_are_the_filters_rows_on_the_tangent_space():
    """`poses.Couplings` against `ekf.coupling_rows` · (q ⊖ zero) / std, a continuous and a prismatic joint included."""
    config = MarkerModel.from_yaml(CHAIN).config
    couplings = (CouplingConfig("j_cont", "j_rev", -0.5, 0.2), CouplingConfig("j_pri", "j_cont", 0.01, 0.003))
    model = MarkerModel(dataclasses.replace(config, couplings=couplings))
    rows, variance = coupling_rows(model)
    rng = np.random.default_rng(16)
    qs = np.array([model.random_configuration(rng) for _ in range(8)])
    expected = np.array([rows @ model.difference(model.neutral(), q) for q in qs]) / np.sqrt(variance)
    assert_close(Couplings(model).residuals(qs), expected, atol=1e-12)
    assert_close(Couplings(model).jacobian, rows / np.sqrt(variance)[:, None], atol=0.0)


def test_farthest_point_sampling_is_spread():
    features = np.concatenate([np.zeros((50, 2)), np.eye(2), -np.eye(2)])
    picked = farthest_point_sampling(features, 5)
    assert sorted(picked.tolist())[1:] == [50, 51, 52, 53]
