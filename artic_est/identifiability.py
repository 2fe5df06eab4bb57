"""What the markers can tell: parameter directions the data leaves to the priors.

The per-frame poses are nuisance unknowns: each frame's Fisher information on p is the Schur
complement Jp' W Jp - Jp' W Jq (Jq' W Jq)^+ Jq' W Jp (W = 1 / marker variance). In coordinates
whitened by the prior stds, an eigenvalue of the summed information is the ratio of what the
data tells along that direction to what the prior tells; a ratio below `threshold` means the
prior decides it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .model import MarkerModel

Array = npt.NDArray[np.float64]
DEFAULT_THRESHOLD = 0.1
DEFAULT_FRAMES = 20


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


def frame_information(model: MarkerModel, p: Array, qs: Array, visible: Array | None = None) -> Array:
    """Fisher information on p (P, P) of frames at poses qs (N, nq), poses eliminated.

    Args:
        visible: Optional (N, M) mask of markers seen in each frame.
    """
    weights = np.repeat(1.0 / model.marker_std**2, 3)
    info = np.zeros((len(p), len(p)))
    model.set_params(p)
    for i, q in enumerate(qs):
        positions, jq = model.kinematics(q)
        jp = model.param_jacobian(positions).reshape(-1, len(p))
        jq = jq.reshape(-1, model.nv)
        w = weights if visible is None else weights * np.repeat(visible[i], 3)
        a = jp.T @ (w[:, None] * jp)
        b = jp.T @ (w[:, None] * jq)
        c = jq.T @ (w[:, None] * jq)
        info += a - b @ np.linalg.pinv(c, rcond=1e-10, hermitian=True) @ b.T
    return info


def spanning_poses(model: MarkerModel, n: int = DEFAULT_FRAMES, seed: int = 0) -> Array:
    """n poses (n, nq) drawn inside the joint limits: a recording that moves every joint."""
    rng = np.random.default_rng(seed)
    return np.array([model.random_configuration(rng, margin=0.1) for _ in range(n)])


def prior_decided_directions(
    model: MarkerModel,
    qs: Array | None = None,
    visible: Array | None = None,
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
    ratios, vectors = np.linalg.eigh(scale[:, None] * info * scale[None, :])
    directions = []
    for ratio, v in zip(ratios, vectors.T):
        if ratio >= threshold:
            break
        v = v * np.sign(v[np.argmax(np.abs(v))])
        big = np.flatnonzero(np.abs(v) >= 0.3 * np.abs(v).max())
        big = big[np.argsort(-np.abs(v[big]))]
        params = tuple((model.params.names[free[k]], float(v[k])) for k in big)
        directions.append(Direction(params, _compensating_joints(model, qs, free, scale * v), float(max(ratio, 0.0))))
    return directions


def _compensating_joints(model: MarkerModel, qs: Array, free: Array, dp_free: Array) -> tuple[str, ...]:
    """Joints whose angles move most (least squares) to cancel a parameter change dp."""
    dp = np.zeros(len(model.p))
    dp[free] = dp_free
    shift = np.zeros(model.nv)
    for q in qs:
        positions, jq = model.kinematics(q)
        jp = model.param_jacobian(positions).reshape(-1, len(dp))
        dq, *_ = np.linalg.lstsq(jq.reshape(-1, model.nv), -jp @ dp, rcond=1e-10)
        shift += np.abs(dq)
    shift /= len(qs)
    if shift.max() < 1e-3:
        return ()
    return tuple(
        name for name in model.joint_names if shift[model.joint_tangent_index(name)] >= 0.3 * shift.max()
    )
