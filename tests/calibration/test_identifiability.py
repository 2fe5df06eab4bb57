"""What the markers can tell (identifiability.py): the prior-decided directions held in the filter's covariance, one per
finger on the whole hand; the told part of a change, the identified directions, the prior's square root.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.identifiability import (
    DEFAULT_THRESHOLD,
    INVISIBLE,
    _turn,
    frame_information,
    identified_directions,
    on_conventions,
    prior_root,
    spanning_poses,
    told_part,
)
from artic_est.calibration.poses import marker_positions, seed_poses
from artic_est.sources import simulate

from conftest import CHAIN_FLOATING, INDEX_FINGER, assert_close
from hands import FINGERS, HAND


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


def test_covariance_keeps_only_what_the_markers_tell(scenario):
    """The index finger's two prior-decided directions carry no variance into the filter."""
    _, result, _, _ = scenario
    cov = result.model.param_covariance
    eigenvalues = np.linalg.eigvalsh(cov)
    assert np.sum(eigenvalues < 1e-12 * eigenvalues.max()) == 2
    assert np.min(eigenvalues) > -1e-12 * eigenvalues.max()


@pytest.fixture(scope="module")
def hand() -> MarkerModel:
    return MarkerModel.from_yaml(HAND)


def test_calibration_reports_each_distal_marker_about_its_joint(hand):
    """Regression: the five exact null directions (each distal marker rotated about its DIP / IP axis)
    are reported one per finger, as `check` lists them, not as arbitrary mixtures of the fingers."""
    data, _ = simulate(hand, seconds=3.0, rate=100.0, noise=0.003, seed=2)
    result = calibrate(hand, data.markers, frames=20)
    invisible = [d for d in result.directions if d.ratio < 1e-6]
    assert len(invisible) == 5, result.unidentified
    joints = {"thumb": "thumb_ip"} | {f: f"{f}_dip" for f in FINGERS}
    for finger, joint in joints.items():
        (direction,) = [d for d in invisible if d.parameters[0][0].startswith(f"{finger}_distal.")]
        assert {name for name, _ in direction.parameters} <= {f"{finger}_distal.x", f"{finger}_distal.z"}  # in the flexion plane
        assert direction.joints == (joint,)
        assert all(result.prior_decided[hand.params.index(name)] for name, _ in direction.parameters)


def whitened(model: MarkerModel, information: np.ndarray) -> np.ndarray:
    """The data's information (P, P) in prior-std units, S I S (S = diag(prior std)): the data/prior ratios."""
    std = model.params.std
    return std[:, None] * information * std[None, :]


def test_told_part_removes_a_change_the_markers_cannot_see_and_keeps_a_told_one(finger):
    """Along an invisible direction the markers moved by the change fit at the old parameters (the poses absorb it):
    told_part removes that change, and keeps one along a told direction, which the poses cannot absorb."""
    information = frame_information(finger, finger.p, spanning_poses(finger, 50))
    ratios, vectors = np.linalg.eigh(whitened(finger, information))
    assert ratios[0] < INVISIBLE and ratios[-1] > DEFAULT_THRESHOLD
    std = finger.params.std
    unseen, seen = 0.2 * std * vectors[:, 0], 0.2 * std * vectors[:, -1]  # a fifth of a prior std each
    assert np.abs(told_part(finger, unseen, information=information)).max() < 1e-9 * np.abs(unseen).max()
    assert_close(told_part(finger, seen, information=information), seen, atol=1e-9 * np.abs(seen).max())
    assert_close(told_part(finger, seen + 3.0 * unseen, information=information), seen, atol=1e-9 * np.abs(seen).max())
    poses = spanning_poses(finger, 10, seed=3)
    for change, fits in ((unseen, True), (seen, False)):
        moved = marker_positions(finger.with_params(finger.p + change), poses)
        worst = np.abs(marker_positions(finger, seed_poses(finger, moved)) - moved).max()  # [m]
        assert (worst < 2e-4) == fits, worst  # measured 0.07 mm (second order) and 10.7 mm


def test_on_conventions_turns_a_far_turned_link_back_exactly(finger):
    """The distal link's markers turned 0.7 rad about its joint (every pose's angle shifted back: the same markers) are
    turned back to the config exactly, a told change (a segment length) kept; undone linearly they land millimetres
    off, the markers pulled off their circle."""
    model, layout = finger.pin_model, finger.layout
    distal = int(layout.marker_joint.max())  # the last joint: its link carries markers and nothing else
    mine = np.flatnonzero(layout.marker_joint == distal)
    data = model.createData()
    q = pin.neutral(model)
    turned_q = q.copy()
    turned_q[model.idx_qs[distal]] += 0.7
    pin.forwardKinematics(model, data, q)
    before = data.oMi[distal].copy()
    pin.forwardKinematics(model, data, turned_q)
    turn = before.inverse() * data.oMi[distal]  # the joint frame's motion, in itself
    offsets = np.arange(len(finger.p))[finger.params.offsets].reshape(-1, 3)
    turned = finger.p.copy()
    for i in mine:
        r, t = layout.link_rot[i], layout.link_trans[i]
        turned[offsets[i]] = r.T @ (turn.act(r @ finger.p[offsets[i]] + t) - t)
    poses = spanning_poses(finger, 50)
    back = poses.copy()
    back[:, model.idx_qs[distal]] -= 0.7
    assert_close(marker_positions(finger.with_params(turned), back), marker_positions(finger, poses), atol=1e-12)
    longer = np.zeros_like(turned)
    longer[finger.params.segments.start] = 0.004  # the first segment 4 mm longer: told
    information = frame_information(finger, turned + longer, back)
    assert_close(on_conventions(finger, turned + longer, information, finger.p), finger.p + longer, atol=1e-9)
    linear = finger.p + told_part(finger, turned + longer - finger.p, information=information)
    assert np.abs(linear - finger.p - longer).max() > 1e-3


def test_on_conventions_turns_a_far_turned_base_back_exactly(finger):
    """The fixed base and the markers on it turned 0.6 rad about the first joint's axis (that joint's angle shifted
    back: the same markers, by the model's own kinematics) are turned back exactly, a told change kept."""
    model = finger.pin_model
    first = int(np.flatnonzero(np.asarray(model.parents) == 0)[1])  # the joint on the root (0 is the universe)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    axis = np.asarray(data.joints[first].S)[3:].ravel()
    turned = _turn(finger, first, axis, proximal=True)(finger.p, 0.6)
    poses = spanning_poses(finger, 50)
    back = poses.copy()
    back[:, model.idx_qs[first]] -= 0.6
    assert_close(marker_positions(finger.with_params(turned), back), marker_positions(finger, poses), atol=1e-12)
    longer = np.zeros_like(turned)
    longer[finger.params.segments.start] = 0.004
    information = frame_information(finger, turned + longer, back)
    assert_close(on_conventions(finger, turned + longer, information, finger.p), finger.p + longer, atol=1e-7)


def test_on_conventions_turns_a_floating_roots_markers_back():
    """A floating base's markers turned 0.6 rad about the joint on the root (the base and that joint's angle absorb it:
    the information cannot tell the turn) are turned back to the config's."""
    chain = MarkerModel.from_yaml(CHAIN_FLOATING)
    model = chain.pin_model
    on_root = int(np.flatnonzero(np.asarray(model.parents) == 1)[0])  # the joint on the free flyer's body
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    axis = np.asarray(data.joints[on_root].S)[3:].ravel()
    turned = _turn(chain, on_root, axis, proximal=True)(chain.p, 0.6)
    assert np.abs(turned - chain.p).max() > 1e-3
    information = frame_information(chain, turned, spanning_poses(chain, 50))
    assert_close(on_conventions(chain, turned, information, chain.p), chain.p, atol=1e-7)


def test_identified_directions_are_one_prior_std_each_and_leave_only_what_the_priors_decide(finger):
    information = frame_information(finger, finger.p, spanning_poses(finger))
    directions, ratios = identified_directions(finger, information)
    scaled = directions / finger.params.std[:, None]  # in prior stds
    assert_close(scaled.T @ scaled, np.eye(len(ratios)), atol=1e-12)
    assert_close(directions.T @ information @ directions, np.diag(ratios), atol=1e-9 * ratios.max())
    assert ratios.min() >= DEFAULT_THRESHOLD
    rest = scipy.linalg.null_space(scaled.T)  # the prior-whitened complement
    assert rest.shape[1] == len(finger.p) - len(ratios) >= 2
    assert np.linalg.eigvalsh(rest.T @ whitened(finger, information) @ rest).max() < DEFAULT_THRESHOLD
    # with a prior covariance of rank 5: directions in its range only, each one std of it
    root = directions[:, :5] * np.linspace(0.5, 2.0, 5)
    prior = root @ root.T
    within, within_ratios = identified_directions(finger, information, covariance=prior)
    assert 1 <= within.shape[1] <= 5 and within_ratios.min() >= DEFAULT_THRESHOLD
    assert_close(within - root @ np.linalg.lstsq(root, within, rcond=None)[0], 0.0, atol=1e-12)
    assert_close(within.T @ np.linalg.pinv(prior) @ within, np.eye(within.shape[1]), atol=1e-6)


def test_prior_root_squares_to_the_prior_covariance(finger):
    root = prior_root(finger)
    assert root.shape == (len(finger.p), int(np.sum(finger.params.std > 0)))
    assert_close(root @ root.T, np.diag(finger.params.std**2), atol=0.0)
    rng = np.random.default_rng(4)
    factor = rng.normal(size=(len(finger.p), 6)) * finger.params.std[:, None]
    covariance = factor @ factor.T  # rank 6
    root = prior_root(finger, covariance)
    assert root.shape[1] == 6
    assert_close(root @ root.T, covariance, atol=1e-12 * np.abs(covariance).max())
