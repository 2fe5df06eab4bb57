"""Per-frame inverse kinematics: the pose that best explains one marker frame (damped Gauss-Newton).

Used to seed calibration's per-frame poses and to start (and re-acquire) the filter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from .model import MarkerModel

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class IKResult:
    """Result of `solve_ik`.

    Attributes:
        q: Configuration (nq,).
        rms_m: RMS distance between measured and model markers over the visible ones [m].
        iterations: Gauss-Newton iterations taken.
        n_visible: Markers used.
    """

    q: Array
    rms_m: float
    iterations: int
    n_visible: int


def rigid_alignment(model_points: Array, data_points: Array) -> pin.SE3:
    """The world motion that best superposes model_points (N, 3) onto data_points (N, 3) [m] (Kabsch)."""
    mc, dc = model_points.mean(0), data_points.mean(0)
    u, _, vt = np.linalg.svd((data_points - dc).T @ (model_points - mc))
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    return pin.SE3(rot, dc - rot @ mc)


def align_base(model: MarkerModel, frame: Array, q: Array) -> Array:
    """For a floating base: q with its root pose moved to best superpose the markers (Kabsch).

    Needs 3 visible markers; otherwise q is returned unchanged.
    """
    visible = ~np.isnan(frame).any(axis=1)
    if not model.floating or visible.sum() < 3:
        return q
    motion = rigid_alignment(model.positions(q)[visible], frame[visible])
    out = q.copy()
    out[:7] = pin.SE3ToXYZQUAT(motion * pin.XYZQUATToSE3(q[:7]))
    return out


def solve_ik(
    model: MarkerModel,
    frame: npt.ArrayLike,
    q0: npt.ArrayLike | None = None,
    iterations: int = 30,
    tolerance: float = 1e-10,
    damping: float = 1e-6,
) -> IKResult:
    """The configuration whose markers best fit `frame` (M, 3) [m] (NaN rows ignored), inside the limits.

    Starts at q0 (default: the zero pose, base aligned by Kabsch for a floating base).
    Minimises the noise-weighted squared residual by damped Gauss-Newton with step halving.
    """
    frame = np.asarray(frame, dtype=float)
    visible = ~np.isnan(frame).any(axis=1)
    q = align_base(model, frame, model.neutral()) if q0 is None else np.array(q0, dtype=float)
    model.clip(q)
    if not visible.any():
        return IKResult(q, float("nan"), 0, 0)
    weights = np.repeat(1.0 / model.marker_std[visible], 3)
    target = frame[visible].reshape(-1)

    def residual_and_jacobian(q: Array) -> tuple[Array, Array]:
        positions, jac = model.kinematics(q)
        r = (positions[visible].reshape(-1) - target) * weights
        return r, jac[visible].reshape(-1, model.nv) * weights[:, None]

    r, jac = residual_and_jacobian(q)
    cost = float(r @ r)
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 - `it` is read after the loop: the iterations taken
        hessian = jac.T @ jac
        hessian[np.diag_indices_from(hessian)] += damping * (1.0 + np.diag(hessian))
        step = -np.linalg.solve(hessian, jac.T @ r)
        for _ in range(8):  # step halving keeps every accepted step a descent
            q_new = model.clip(model.integrate(q, step))
            r_new, jac_new = residual_and_jacobian(q_new)
            cost_new = float(r_new @ r_new)
            if cost_new <= cost:
                break
            step *= 0.5
        else:
            break
        converged = cost - cost_new <= tolerance * max(cost, 1e-300)
        q, r, jac, cost = q_new, r_new, jac_new, cost_new
        if converged:
            break
    residual = frame[visible] - model.positions(q)[visible]
    return IKResult(q, float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))), it, int(visible.sum()))
