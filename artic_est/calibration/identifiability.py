"""What the markers can tell: parameter directions the data leaves to the priors.

The per-frame poses are nuisance unknowns: each frame's Fisher information on p is the Schur
complement Jp' W Jp - Jp' W Jq (Jq' W Jq + C'C)^+ Jq' W Jp (W = 1 / marker variance, C the
config's soft couplings as whitened rows on the pose: part of the model, like the priors on p).
In coordinates whitened by the prior stds, an eigenvalue of the summed information is the ratio
of what the data tells along that direction to what the prior tells; a ratio below `threshold`
means the prior decides it.

Those directions span a subspace; within it any orthonormal basis is as true as the eigenvectors,
which are arbitrary where ratios (nearly) coincide: five fingers each with one invisible
direction give a 5-dimensional null space whose eigenvectors mix the fingers. The directions
reported are the subspace's sparsest basis (varimax), rotated separately among the invisible
directions (ratio < `INVISIBLE`) and among the weakly seen ones, each with its own ratio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import minimize_scalar

from ..body.model import MarkerModel
from .poses import Couplings

Array = npt.NDArray[np.float64]
DEFAULT_THRESHOLD = 0.1
DEFAULT_FRAMES = 20
INVISIBLE = 1e-6  # data/prior information ratio below which a direction counts as invisible
_VARIMAX_ITERATIONS = 200
_VARIMAX_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Direction:
    """A parameter direction the data barely sees.

    Attributes:
        parameters: (name, weight) of the parameters that move along it, weights in prior-std units.
        joints: Tracked joints whose angles shift to compensate.
        ratio: Data information over prior information along the direction (0 = invisible).
    """

    parameters: tuple[tuple[str, float], ...]
    joints: tuple[str, ...]
    ratio: float

    def describe(self) -> str:
        """One line, e.g. 'base.rz -0.71, m1.y +0.50 with mcp_abd (data/prior 0.000)'."""
        moved = ", ".join(f"{n} {w:+.2f}" for n, w in self.parameters)
        joints = f" with {', '.join(self.joints)}" if self.joints else ""
        return f"{moved}{joints} (data/prior information {self.ratio:.3f})"


def frame_information(model: MarkerModel, p: Array, qs: Array, visible: npt.NDArray[np.bool_] | Array | None = None) -> Array:
    """Fisher information on p (P, P) of frames at poses qs (N, nq), poses eliminated (couplings included); the model's p unchanged.

    Args:
        visible: Optional (N, M) mask of markers seen in each frame.
    """
    with model.parameters_at(p):
        _, jq, jp = model.batch_kinematics(qs)
    n = len(qs)
    w = np.broadcast_to(np.repeat(1.0 / model.marker_std**2, 3), (n, 3 * model.n_markers))
    if visible is not None:
        w = w * np.repeat(visible, 3, axis=1)
    jq, jp = jq.reshape(n, -1, model.nv), jp.reshape(n, -1, len(p))  # (N, 3M, nv), (N, 3M, P)
    coupling = Couplings(model).jacobian
    wjq = w[:, :, None] * jq
    a = jp.transpose(0, 2, 1) @ (w[:, :, None] * jp)  # (N, P, P)
    b = jp.transpose(0, 2, 1) @ wjq  # (N, P, nv)
    c = jq.transpose(0, 2, 1) @ wjq + coupling.T @ coupling  # (N, nv, nv)
    info = np.sum(a - b @ np.linalg.pinv(c, rcond=1e-10, hermitian=True) @ b.transpose(0, 2, 1), axis=0)
    return 0.5 * (info + info.T)


def spanning_poses(model: MarkerModel, n: int = DEFAULT_FRAMES, seed: int = 0) -> Array:
    """n poses (n, nq) drawn inside the joint limits: a recording that moves every joint."""
    rng = np.random.default_rng(seed)
    return np.array([model.random_configuration(rng, margin=0.1) for _ in range(n)])


def prior_decided_directions(
    model: MarkerModel,
    qs: Array | None = None,
    visible: npt.NDArray[np.bool_] | Array | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    information: Array | None = None,
) -> list[Direction]:
    """Directions of the free parameters (prior std > 0) that the data at poses qs barely sees.

    Without qs, poses spanning the joint limits stand in for a recording (what `check` reports).
    `information` (P, P), when given, replaces `frame_information(model, model.p, qs, visible)`
    (calibration passes the one it has, robust weights included).
    """
    qs = spanning_poses(model) if qs is None else qs
    free = np.flatnonzero(model.params.std > 0)
    if free.size == 0:
        return []
    if information is None:
        information = frame_information(model, model.p, qs, visible)
    info = information[np.ix_(free, free)]
    scale = model.params.std[free]
    whitened = scale[:, None] * info * scale[None, :]
    ratios, vectors = np.linalg.eigh(whitened)
    invisible, weak = ratios < INVISIBLE, (ratios >= INVISIBLE) & (ratios < threshold)
    basis = np.concatenate([_varimax(vectors[:, invisible]), _varimax(vectors[:, weak])], axis=1)  # (n_free, k)
    if basis.shape[1] == 0:
        return []
    basis = basis * np.sign(basis[np.argmax(np.abs(basis), axis=0), np.arange(basis.shape[1])])
    direction_ratios = np.maximum(np.einsum("ik,ij,jk->k", basis, whitened, basis), 0.0)
    joints = _compensating_joints(model, qs, free, scale[:, None] * basis)
    directions = []
    for k in np.argsort(direction_ratios, kind="stable"):
        v = basis[:, k]
        big = np.flatnonzero(np.abs(v) >= 0.3 * np.abs(v).max())
        big = big[np.argsort(-np.abs(v[big]))]
        params = tuple((model.params.names[free[i]], float(v[i])) for i in big)
        directions.append(Direction(params, joints[k], float(direction_ratios[k])))
    return directions


def _varimax(vectors: Array) -> Array:
    """The orthonormal basis (n, k) of the span of orthonormal `vectors` (n, k) with the sparsest loadings (varimax)."""
    k = vectors.shape[1]
    if k < 2:
        return vectors
    rotation = np.eye(k)
    objective = 0.0
    for _ in range(_VARIMAX_ITERATIONS):
        loadings = vectors @ rotation
        u, s, vt = np.linalg.svd(vectors.T @ (loadings**3 - loadings * np.sum(loadings**2, axis=0) / len(vectors)))
        rotation = u @ vt
        if s.sum() <= objective * (1.0 + _VARIMAX_TOLERANCE):
            break
        objective = s.sum()
    return vectors @ rotation


def _compensating_joints(model: MarkerModel, qs: Array, free: npt.NDArray[np.intp], dp_free: Array) -> list[tuple[str, ...]]:
    """For each parameter change dp (columns of dp_free (n_free, k)): the joints whose values move most
    (least squares, couplings included) to cancel it."""
    n, k = len(qs), dp_free.shape[1]
    dp = np.zeros((len(model.p), k))
    dp[free] = dp_free
    _, jq, jp = model.batch_kinematics(qs)
    coupling = Couplings(model).jacobian
    jq = np.concatenate([jq.reshape(n, -1, model.nv), np.broadcast_to(coupling, (n,) + coupling.shape)], axis=1)
    moved = np.concatenate([jp.reshape(n, -1, len(model.p)) @ dp, np.zeros((n, len(coupling), k))], axis=1)
    shift = np.mean(np.abs(np.linalg.pinv(jq, rcond=1e-10) @ -moved), axis=0)  # (nv, k)
    columns = [model.joint_tangent_index(name) for name in model.joint_names]
    out: list[tuple[str, ...]] = []
    for s in shift.T:
        if s.max() < 1e-3:
            out.append(())
        else:
            out.append(tuple(name for name, c in zip(model.joint_names, columns) if s[c] >= 0.3 * s.max()))
    return out


def prior_root(model: MarkerModel, covariance: Array | None = None) -> Array:
    """A square root R (P, k) of the parameters' prior covariance, R R' = C, over its range (k = rank).

    Default C = diag(prior std²) over the free parameters (R's columns: the free parameters, each
    scaled by its std); a calibration's posterior (`MarkerModel.param_covariance`, held along the
    directions it left to the priors) gives its eigenvectors scaled by their stds.
    """
    if covariance is None:
        free = np.flatnonzero(model.params.std > 0)
        root = np.zeros((len(model.p), free.size))
        root[free, np.arange(free.size)] = model.params.std[free]
        return root
    values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    keep = values > 1e-12 * max(float(values.max(initial=0.0)), 1e-300)
    return vectors[:, keep] * np.sqrt(values[keep])


def identified_directions(
    model: MarkerModel, information: Array, threshold: float = DEFAULT_THRESHOLD, covariance: Array | None = None
) -> tuple[Array, Array]:
    """The directions of the free parameters the data tell, and how well.

    In the prior-whitened parameters z (p = R z, `prior_root`: default p_k / std_k) the data's
    information `information` (P, P) has eigenvectors v_j and data/prior ratios μ_j; kept are
    those with μ_j ≥ `threshold`.

    Args:
        covariance: The prior's covariance (P, P) (default diag(std²) of the model's priors).

    Returns:
        The directions (P, r) in parameter units, R v_j (zero rows for held parameters), and
        their ratios μ_j (r,).
    """
    root = prior_root(model, covariance)
    if root.shape[1] == 0:
        return np.zeros((len(model.p), 0)), np.zeros(0)
    ratios, vectors = np.linalg.eigh(root.T @ information @ root)
    keep = ratios >= threshold
    return root @ vectors[:, keep], ratios[keep]


def identifiable_covariance(
    model: MarkerModel, information: Array, threshold: float = DEFAULT_THRESHOLD, prior_only: bool = False
) -> Array:
    """The parameters' covariance (P, P) without the directions the data leaves to the priors.

    In the prior-whitened parameters (p_k / std_k) the data's information has eigenvectors v_j
    and data/prior ratios μ_j; the posterior covariance is Σ_j v_j v_j' / (1 + μ_j). The
    directions with μ_j < `threshold` (those `prior_decided_directions` reports) are conventions of
    the config — where the zero pose puts a lone marker, the base about an axis the markers cannot
    tell — not uncertainties a filter can reduce or a calibration got wrong: they are held (zero
    variance) here, so a filter carrying this covariance neither widens the angles by a prior's
    width nor drifts along them (an EKF linearised at its moving estimate would).

    Args:
        information: The data's information on p (P, P) (priors excluded), e.g.
            `CalibrationResult.information`.
        prior_only: The prior's covariance restricted to the identifiable directions (μ dropped).
    """
    directions, ratios = identified_directions(model, information, threshold)
    cov = (directions * (1.0 if prior_only else 1.0 / (1.0 + ratios))) @ directions.T
    return 0.5 * (cov + cov.T)


def filter_covariance(model: MarkerModel, told_information: Array, information: Array) -> Array:
    """The covariance (P, P) a filter carries: the posterior along the directions both informations tell.

    `told_information` (P, P) decides the calibration's directions (those it left to the priors are
    the config's conventions, held); of those, the ones `information` (P, P) also tells keep its
    posterior (e.g. a whole recording's, or the same frames' at the noise the residuals show).
    """
    moved, _ = identified_directions(model, told_information)
    kept, ratios = identified_directions(model, information, covariance=moved @ moved.T)
    cov = (kept / (1.0 + ratios)) @ kept.T
    return 0.5 * (cov + cov.T)


def told_part(model: MarkerModel, delta: npt.ArrayLike, qs: Array | None = None, information: Array | None = None) -> Array:
    """A parameter change delta (P,) without its components along the directions markers cannot tell.

    Those directions are conventions of the config (where the zero pose puts a lone marker, the
    base about an axis nothing sees): a subject that differs from the config only there is the
    same subject with other zero angles. The projection is the prior-whitened one calibration sees,
    with the data's `information` (P, P) on p, default that of poses qs (default `spanning_poses`
    over the limits). Held parameters keep their change.
    """
    delta = np.asarray(delta, dtype=float)
    if information is None:
        information = frame_information(model, model.p, spanning_poses(model, 200) if qs is None else qs)
    keep = identifiable_covariance(model, information, prior_only=True)  # S V V' S
    std = model.params.std
    free = std > 0
    out = delta.copy()
    out[free] = (keep @ np.where(free, delta / np.where(free, std, 1.0) ** 2, 0.0))[free]
    return out


LINEAR_ROTATION_RAD = 0.05  # a convention's turn below this is undone linearly (its error ~ r φ²/2: 0.1 mm at 10 cm)
_TURN_GRID = np.linspace(-np.pi, np.pi, 181)  # 2° apart: the turns tried for the one nearest the reference, then refined


def on_conventions(model: MarkerModel, p: Array, information: Array, reference: Array) -> Array:
    """p (P,) moved to the config's conventions: its move from `reference` (P,) along the directions the data
    leave to the priors undone (`told_part`), a turn about a joint's axis undone exactly (the poses that fit p fit
    the result with that joint's angle turned back).

    A solve can turn the markers of a link that carries no other parameter (a distal phalanx) far
    about its joint's axis, or a fixed base with the markers on it about its first joint's, while that
    joint's angle shifts to match: the data cannot tell (TriFinger's finger: its lower link 43°;
    tests/models/reach.yaml: its elbow's link 80°, its base 37°; the index finger's DIP 17°). Undone
    linearly, a turn that far leaves the markers off their circle (TriFinger's two lower markers 18 mm
    further apart: the filter's likelihood 34,000 nats down, and a whole-recording fit from there
    diverged). So each such turn (`_turn`; beyond `LINEAR_ROTATION_RAD`) is undone exactly, to the
    angle nearest `reference` in the prior's stds, the information (P, P) carried along; the rest of
    the move is undone linearly.
    """
    p, information = np.array(p, dtype=float), np.array(information, dtype=float)
    prm = model.params
    weights = np.where(prm.std > 0, 1.0 / np.where(prm.std > 0, prm.std, 1.0) ** 2, 0.0)
    data = model.pin_model.createData()
    pin.forwardKinematics(model.pin_model, data, pin.neutral(model.pin_model))
    for j in range(1, model.pin_model.njoints):
        motion = np.asarray(data.joints[j].S).reshape(6, -1)
        if motion.shape[1] != 1 or np.any(motion[:3]):
            continue  # not a revolute joint
        axis = motion[3:, 0] / np.linalg.norm(motion[3:, 0])
        for proximal in (False, True):
            if proximal and not _at_the_roots_joint(model, j):
                continue  # the root's markers turn about a joint on the root only (or a later axis of a ball there)
            turned = _turn(model, j, axis, proximal)
            tangent = (turned(p, 1e-6) - turned(p, -1e-6)) / 2e-6
            if not tangent.any() or not tangent @ information @ tangent < DEFAULT_THRESHOLD * (tangent**2 @ weights):
                continue  # nothing turns, or the data tell this turn: not a convention
            angle = _nearest_turn(turned, p, weights, reference)
            if abs(angle) <= LINEAR_ROTATION_RAD:
                continue
            jacobian = np.column_stack([(turned(p + h, angle) - turned(p - h, angle)) / 2e-7 for h in 1e-7 * np.eye(len(p))])
            back = np.linalg.pinv(jacobian)
            p, information = turned(p, angle), back.T @ information @ back
    return reference + told_part(model, p - reference, information=information)


def _nearest_turn(turned, p: Array, weights: Array, reference: Array) -> float:
    """The angle [rad] (within ±π) that `turned(p, angle)` brings nearest `reference` (P,) in the prior's weights (P,) (1/std²)."""

    def far(angle: float) -> float:
        return float(weights @ (turned(p, angle) - reference) ** 2)

    nearest = float(_TURN_GRID[int(np.argmin([far(a) for a in _TURN_GRID]))])
    spacing = _TURN_GRID[1] - _TURN_GRID[0]
    return float(minimize_scalar(far, bounds=(nearest - spacing, nearest + spacing), method="bounded", options={"xatol": 1e-10}).x)


def _root_joint(model: MarkerModel) -> int:
    """The joint carrying the root link: the free flyer of a floating base, else the universe (0)."""
    return 1 if model.floating else 0


def _at_the_roots_joint(model: MarkerModel, joint: int) -> bool:
    """Whether the joint is on the root, or at the origin of the one on the root with none between moving it (a ball's
    later axes: three revolutes at one point)."""
    pm, root = model.pin_model, _root_joint(model)
    while pm.parents[joint] != root:
        if joint <= root or np.any(pm.jointPlacements[joint].translation):
            return False
        joint = pm.parents[joint]
    return joint > root


def _turn(model: MarkerModel, joint: int, axis: Array, proximal: bool):
    """`turned(p, angle)` -> p (P,) with the markers of the joint's link (`proximal`: the root's markers and a fixed
    base's pose, the other way; a floating base's pose is a pose's) turned by angle [rad] about the joint's axis (its
    frame's `axis`, (3,)) through its origin: with the joint's angle (`proximal` and a later axis of a ball: the ball's
    angles) turned back, every marker stays where it was."""
    layout, prm = model.layout, model.params
    offsets = np.arange(len(model.p))[prm.offsets].reshape(-1, 3)  # (M, 3) each marker's offset parameters
    mine = np.flatnonzero(model.root_markers if proximal else layout.marker_joint == joint)
    rot, trans = layout.link_rot[mine], layout.link_trans[mine]  # each marker's link in its joint's frame

    placements: dict[bytes, pin.SE3] = {}  # the joint's placement in the root's frame at the zero pose, per p

    def in_root(p: Array) -> pin.SE3:
        key = p.tobytes()
        if key not in placements:
            at = model.with_params(p)
            data = at.pin_model.createData()
            pin.forwardKinematics(at.pin_model, data, pin.neutral(at.pin_model))
            placements[key] = data.oMi[_root_joint(model)].inverse() * data.oMi[joint]
        return placements[key]

    def turned(p: Array, angle: float) -> Array:
        out = p.copy()
        if proximal:  # in the root's frame, about the joint's origin there
            placement = in_root(p)
            origin, spin = placement.translation, pin.exp3(angle * (placement.rotation @ axis))
            if not model.floating:
                base_rot = model._prior_rot @ pin.exp3(p[3:6])
                out[0:3] = p[0:3] + base_rot @ (origin - spin @ origin)
                out[3:6] = pin.log3(model._prior_rot.T @ base_rot @ spin)
            move = lambda y: spin.T @ (y - origin) + origin  # noqa: E731
        else:
            spin = pin.exp3(angle * axis)
            move = lambda y: spin @ y  # noqa: E731
        for i, r, t in zip(mine, rot, trans):
            out[offsets[i]] = r.T @ (move(r @ p[offsets[i]] + t) - t)
        return out

    return turned
