"""The simulation's motion: smooth joint and floating-base trajectories inside the limits, q, qd, qdd analytic.

Every tracked joint follows s(t) in [-1, 1] (`_Signals`: three sinusoids plus a chain of
minimum-jerk reaches, both C2) mapped into its limits shrunk by `MARGIN`; a floating base moves
about its prior pose (`_base_motion`). `artic_est.sources.sim` documents the whole simulation.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.spatial.transform import Rotation

from ..body.joints import JointTable
from ..body.model import MarkerModel

Array = npt.NDArray[np.float64]

MARGIN = 0.05
"""Fraction of each joint range kept free at both ends."""
UNBOUNDED_HALF_RANGE = {"rad": 1.0, "m": 0.05}
"""Half-range of the motion of a joint without limits, [rad] or [m]."""
BASE_HALF_RANGE_M = 0.03
"""Half-range of a floating base's motion about its prior position, per axis [m]."""
BASE_HALF_RANGE_RAD = 0.3
"""Half-range of a floating base's Z-Y-X angles about its prior orientation [rad]."""
SINE_WEIGHT = 0.4
"""Share of the sinusoids in each normalised signal; the minimum-jerk reaches have the rest."""
SINE_HZ = (0.3, 1.5)
"""Frequency range of the sinusoids at speed 1 [Hz]."""
REACH_S = (0.5, 1.5)
"""Duration range of one minimum-jerk reach at speed 1 [s]."""


class _Signals:
    """C smooth scalar signals s_c(t) in [-1, 1]: sinusoids plus a chain of minimum-jerk reaches."""

    def __init__(self, rng: np.random.Generator, n: int, seconds: float, speed: float) -> None:
        amplitude = rng.uniform(0.3, 1.0, (n, 3))
        self.amplitude = SINE_WEIGHT * amplitude / amplitude.sum(axis=1, keepdims=True)  # (C, 3)
        self.omega = 2 * np.pi * speed * rng.uniform(*SINE_HZ, (n, 3))  # (C, 3) [rad/s]
        self.phase = rng.uniform(0, 2 * np.pi, (n, 3))
        self.knots, self.targets = [], []
        for _ in range(n):
            knots = [0.0]
            while knots[-1] <= seconds:
                knots.append(knots[-1] + rng.uniform(*REACH_S) / speed)
            self.knots.append(np.array(knots))
            self.targets.append((1 - SINE_WEIGHT) * rng.uniform(-1, 1, len(knots)))

    def sample(self, t: Array) -> tuple[Array, Array, Array]:
        """Values, first and second time derivatives at times t (T,) [s], each of shape (C, T)."""
        angle = self.omega[:, :, None] * t + self.phase[:, :, None]  # (C, 3, T)
        a, w = self.amplitude[:, :, None], self.omega[:, :, None]
        s = np.sum(a * np.sin(angle), axis=1)
        sd = np.sum(a * w * np.cos(angle), axis=1)
        sdd = -np.sum(a * w**2 * np.sin(angle), axis=1)
        for c, (knots, targets) in enumerate(zip(self.knots, self.targets)):
            k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
            duration = knots[k + 1] - knots[k]
            tau = np.clip((t - knots[k]) / duration, 0.0, 1.0)
            step = targets[k + 1] - targets[k]
            s[c] += targets[k] + step * tau**3 * (10 - 15 * tau + 6 * tau**2)
            sd[c] += step / duration * 30 * tau**2 * (1 - tau) ** 2
            sdd[c] += step / duration**2 * 60 * tau * (1 - tau) * (1 - 2 * tau)
        return s, sd, sdd


def _joint_range(t: JointTable, n: int) -> tuple[float, float]:
    """The (centre, half-range) joint row n's motion covers, [rad] or [m]."""
    default = UNBOUNDED_HALF_RANGE[t.units[n]]
    if t.continuous[n]:  # cos, sin
        return 0.0, default
    lo, hi = float(t.lower[n]), float(t.upper[n])
    if not np.isfinite(lo) and not np.isfinite(hi):
        lo, hi = -default, default
    elif not np.isfinite(hi):
        hi = lo + 2 * default
    elif not np.isfinite(lo):
        lo = hi - 2 * default
    span = hi - lo
    return 0.5 * (lo + hi), 0.5 * span * (1 - 2 * MARGIN)


def _axis_rotations(axis: int, angle: Array) -> Array:
    """Rotations about a coordinate axis by angles (T,) [rad], shape (T, 3, 3)."""
    out = np.zeros((len(angle), 3, 3))
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i], out[:, j, j] = c, c
    out[:, i, j], out[:, j, i] = -s, s
    return out


def _base_motion(model: MarkerModel, s: Array, sd: Array, sdd: Array) -> tuple[Array, Array, Array]:
    """A floating base's q[0:7] (T, 7), body twist (T, 6) and its derivative (T, 6) from 6 signals (6, T).

    Position: prior + BASE_HALF_RANGE_M · s[0:3]. Orientation: R_prior · Rz(a) Ry(b) Rx(c) with
    (a, b, c) = BASE_HALF_RANGE_RAD · s[3:6]. Body angular velocity of a product R_1 ... R_n of
    axis rotations: ω = Σ_i B_i e_i θ̇_i with B_i = (R_{i+1} ... R_n)ᵀ, and
    ω̇ = Σ_i (B_i e_i θ̈_i − ω_{>i} × B_i e_i θ̇_i), ω_{>i} the body velocity of R_{i+1} ... R_n.
    Linear: v = Rᵀ ṗ, v̇ = Rᵀ p̈ − ω × v.
    """
    prior = model.config.base.prior
    n = s.shape[1]
    pos, vel, acc = (BASE_HALF_RANGE_M * x[:3].T for x in (s, sd, sdd))  # (T, 3) each
    pos = pos + np.asarray(prior.xyz)
    theta, theta_d, theta_dd = (BASE_HALF_RANGE_RAD * x[3:].T for x in (s, sd, sdd))
    product = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()  # R_{i+1} ... R_n
    omega, omega_d = np.zeros((n, 3)), np.zeros((n, 3))
    for column, axis in reversed(list(enumerate((2, 1, 0)))):  # Rz · Ry · Rx, rightmost first
        e = product[:, axis, :]  # B_i e_i = (R_{i+1} ... R_n)ᵀ e_axis, (T, 3)
        omega_after = omega.copy()
        omega += e * theta_d[:, column, None]
        omega_d += e * theta_dd[:, column, None] - np.cross(omega_after, e * theta_d[:, column, None])
        product = _axis_rotations(axis, theta[:, column]) @ product
    rotation = pin.rpy.rpyToMatrix(np.asarray(prior.rpy, dtype=float)) @ product  # (T, 3, 3)
    v = np.einsum("tji,tj->ti", rotation, vel)
    v_d = np.einsum("tji,tj->ti", rotation, acc) - np.cross(omega, v)
    quat = Rotation.from_matrix(rotation).as_quat()  # (T, 4) x, y, z, w
    flips = np.cumprod(np.where(np.sum(quat[1:] * quat[:-1], axis=1) < 0, -1.0, 1.0))
    quat[1:] *= flips[:, None]  # continuous sign
    return np.hstack([pos, quat]), np.hstack([v, omega]), np.hstack([v_d, omega_d])


def _trajectory(model: MarkerModel, time: Array, speed: float, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """Smooth q (T, nq), qd (T, nv), qdd (T, nv) inside the joint limits."""
    n_base = 6 if model.floating else 0
    signals = _Signals(rng, n_base + len(model.joint_names), float(time[-1]), speed)
    s, sd, sdd = signals.sample(time)  # (C, T)
    n = len(time)
    q = np.tile(model.neutral(), (n, 1))
    qd, qdd = np.zeros((n, model.nv)), np.zeros((n, model.nv))
    if model.floating:
        q[:, :7], qd[:, :6], qdd[:, :6] = _base_motion(model, s[:6], sd[:6], sdd[:6])
    t = model.joint_table
    for row in range(len(t)):  # signal c = n_base + row
        c = n_base + row
        i, v = t.q_index[row], t.v_index[row]
        centre, half = _joint_range(t, row)
        value = centre + half * s[c]
        if t.continuous[row]:
            q[:, i], q[:, i + 1] = np.cos(value), np.sin(value)
        else:
            q[:, i] = value
        qd[:, v], qdd[:, v] = half * sd[c], half * sdd[c]
    return q, qd, qdd
