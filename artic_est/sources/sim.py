"""Simulated motion capture: a virtual body on smooth trajectories seen by a virtual camera system.

The paper's virtual finger and virtual mocap, for any `MarkerModel` (fixed or floating base,
revolute, prismatic and continuous joints):

* **Motion.** Every tracked joint follows s(t) in [-1, 1] mapped into its limits shrunk by
  `MARGIN` of the range on each side: a weighted sum of three sinusoids (random amplitudes and
  phases, 0.3-1.5 Hz × speed) and a chain of minimum-jerk reaches between random targets
  (0.5-1.5 s / speed each). Both parts are C2, so q, qd and qdd are analytic. A joint without
  limits (continuous, or an unbounded URDF range) moves ±1 rad (±5 cm for a prismatic joint).
  A floating base moves ±3 cm about its prior position and ±0.3 rad (Z-Y-X angles) about its prior
  orientation; its qd is the body twist of the pose (pin.integrate's tangent, LOCAL frame).
* **Cameras**, applied in this order, each from its own random stream (so the motion depends on
  the seed only, not on the camera settings): Gaussian noise of std `noise` [m] per coordinate;
  hidden samples (i.i.d. `occlusion`, plus Poisson `bursts` per second that hide one marker or every
  marker of one link for `burst_s` [s]); label swaps (Poisson `swaps` per second, two markers
  exchange labels, visibility included, for 20-200 ms); outliers (each visible labelled sample with
  probability `outliers` is thrown 2-4 cm in a random direction). Hidden samples are NaN.

`Truth` keeps what was injected (`occluded`, `outliers`, `swapped` masks, the burst and swap
events), so tests and benchmarks can check a filter against it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.spatial.transform import Rotation

from ..errors import MarkerDataError
from ..model import MarkerModel
from .base import MarkerData, atomic_output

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
SWAP_S = (0.02, 0.2)
"""Duration range of one label swap [s]."""
OUTLIER_M = (0.02, 0.04)
"""Distance range an outlier is thrown [m]."""

TRUTH_KEYS = ("time", "q", "qd", "joints", "params", "param_names", "markers_clean")
"""Keys every truth file holds (DESIGN.md); `write_truth` adds the rest of `Truth`."""


@dataclass(frozen=True)
class Truth:
    """What a simulated recording really was.

    Attributes:
        time: Timestamps of shape (T,) in [s].
        q: Configurations of shape (T, nq) (see `artic_est.model` for the layout).
        qd: Tangent velocities of shape (T, nv): d/dt of pin.difference(q(t), q(t + dt)) / dt.
        qdd: Tangent accelerations of shape (T, nv), the time derivative of `qd`.
        joints: The tracked joint names (the floating base, if any, is q[0:7] and not listed).
        params: The true parameter vector of shape (P,) (model units: [m], [rad]).
        param_names: The P parameter names.
        markers_clean: Noise-free marker positions of shape (T, M, 3) in [m], by marker (never swapped).
        labels: The M marker names.
        occluded: Hidden samples of shape (T, M), by label (NaN in the markers).
        outliers: Samples thrown 2-4 cm, of shape (T, M), by label.
        swapped: Samples whose label carries another marker's position, of shape (T, M).
        swaps: Swap events of shape (S, 4): first frame, end frame (exclusive), the two marker indices.
        bursts: Burst events of shape (B, 2): first frame, end frame (exclusive).
        burst_markers: The markers each burst hides, of shape (B, M).
        settings: The arguments `simulate` was called with.
    """

    time: Array
    q: Array
    qd: Array
    qdd: Array
    joints: tuple[str, ...]
    params: Array
    param_names: tuple[str, ...]
    markers_clean: Array
    labels: tuple[str, ...] = ()
    occluded: npt.NDArray[np.bool_] | None = None
    outliers: npt.NDArray[np.bool_] | None = None
    swapped: npt.NDArray[np.bool_] | None = None
    swaps: npt.NDArray[np.int64] | None = None
    bursts: npt.NDArray[np.int64] | None = None
    burst_markers: npt.NDArray[np.bool_] | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_frames, n_markers = self.markers_clean.shape[:2]
        defaults = {
            "occluded": np.zeros((n_frames, n_markers), bool),
            "outliers": np.zeros((n_frames, n_markers), bool),
            "swapped": np.zeros((n_frames, n_markers), bool),
            "swaps": np.zeros((0, 4), np.int64),
            "bursts": np.zeros((0, 2), np.int64),
            "burst_markers": np.zeros((0, n_markers), bool),
        }
        for name, default in defaults.items():
            value = getattr(self, name)
            if value is not None:
                default = np.asarray(value, dtype=default.dtype).reshape(-1, *default.shape[1:])
            object.__setattr__(self, name, default)
        for name in ("joints", "param_names", "labels"):
            object.__setattr__(self, name, tuple(str(x) for x in getattr(self, name)))

    @property
    def n_outliers(self) -> int:
        """Number of outlier samples injected."""
        assert self.outliers is not None  # __post_init__ sets every mask and event array
        return int(self.outliers.sum())

    @property
    def n_swaps(self) -> int:
        """Number of label-swap events injected."""
        assert self.swaps is not None
        return len(self.swaps)

    @property
    def n_bursts(self) -> int:
        """Number of occlusion bursts injected."""
        assert self.bursts is not None
        return len(self.bursts)

    @property
    def occlusion_ratio(self) -> float:
        """Fraction of marker samples hidden, i.i.d. and bursts together."""
        assert self.occluded is not None
        return float(self.occluded.mean()) if self.occluded.size else 0.0


# motion ---------------------------------------------------------------------------------------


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


def _joint_range(model: MarkerModel, name: str) -> tuple[float, float]:
    """The (centre, half-range) a joint's motion covers, [rad] or [m]."""
    joint = model.pin_model.joints[model.pin_model.getJointId(name)]
    default = UNBOUNDED_HALF_RANGE["m" if model.config.urdf_info.joints[name].type == "prismatic" else "rad"]
    if joint.nq == 2:  # continuous: cos, sin
        return 0.0, default
    lo, hi = float(model.lower[joint.idx_q]), float(model.upper[joint.idx_q])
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
    for c, name in enumerate(model.joint_names, start=n_base):
        joint = model.pin_model.joints[model.pin_model.getJointId(name)]
        i, v = joint.idx_q, joint.idx_v
        centre, half = _joint_range(model, name)
        value = centre + half * s[c]
        if joint.nq == 2:
            q[:, i], q[:, i + 1] = np.cos(value), np.sin(value)
        else:
            q[:, i] = value
        qd[:, v], qdd[:, v] = half * sd[c], half * sdd[c]
    return q, qd, qdd


# cameras --------------------------------------------------------------------------------------


def _events(rng: np.random.Generator, per_s: float, time: Array, duration: Any) -> npt.NDArray[np.int64]:
    """Poisson events in the recording as (first frame, end frame) rows, at least one frame each.

    `duration` is a fixed [s] or a (low, high) uniform range [s].
    """
    seconds = float(time[-1] - time[0]) + (time[1] - time[0])
    n = rng.poisson(per_s * seconds)
    start = time[0] + rng.uniform(0, seconds, n)
    length = rng.uniform(duration[0], duration[1], n) if isinstance(duration, tuple) else np.full(n, float(duration))
    first = np.minimum(np.searchsorted(time, start), len(time) - 1)
    end = np.maximum(np.searchsorted(time, start + length), first + 1)
    return np.stack([first, np.minimum(end, len(time))], axis=1).astype(np.int64).reshape(n, 2)


def _burst_markers(rng: np.random.Generator, model: MarkerModel, n: int) -> npt.NDArray[np.bool_]:
    """For each of n bursts, the markers it hides (B, M): one marker, or every marker of one link."""
    links = [m.link for m in model.config.markers]
    groups = [np.array([lk == link for lk in links]) for link in dict.fromkeys(links)]
    out = np.zeros((n, model.n_markers), bool)
    for b in range(n):
        if rng.random() < 0.5:
            out[b, rng.integers(model.n_markers)] = True
        else:
            out[b] = groups[rng.integers(len(groups))]
    return out


def _check(name: str, value: float, unit: str, ok: bool, want: str) -> float:
    """`value` as a float if it is finite and `ok`, else a one-line MarkerDataError naming the setting."""
    value = float(value)
    if not (math.isfinite(value) and ok):
        raise MarkerDataError(f"{name}: {value!r}{unit} is not valid for a simulation; give {want}")
    return value


MAX_SIMULATION_BYTES = 4 * 2**30  # a simulation larger than this in memory is refused before any work


def simulate(
    model: MarkerModel,
    seconds: float = 10.0,
    rate: float = 480.0,
    noise: float = 0.003,
    occlusion: float = 0.0,
    bursts: float = 0.0,
    burst_s: float = 0.2,
    outliers: float = 0.0,
    swaps: float = 0.0,
    speed: float = 1.0,
    seed: int = 0,
    params: npt.ArrayLike | None = None,
) -> tuple[MarkerData, Truth]:
    """Simulate a motion-capture recording of `model`.

    Args:
        model: The body; its parameters are restored afterwards.
        seconds: Duration in [s]; frames at k / rate for k < round(seconds · rate).
        rate: Frame rate in [Hz].
        noise: Marker noise std per coordinate in [m].
        occlusion: Probability that a marker sample is hidden, i.i.d., in [0, 1).
        bursts: Occlusion bursts per second [1/s] (Poisson), each hiding one marker or one link's markers.
        burst_s: Duration of a burst in [s].
        outliers: Probability that a visible marker sample is thrown 2-4 cm, in [0, 1].
        swaps: Label swaps per second [1/s] (Poisson), each exchanging two labels for 20-200 ms.
        speed: Time scale of the motion (2 = twice as fast).
        seed: Seed of the random streams (non-negative integer); the motion depends on it only.
        params: True parameter vector (P,); default `model.p`.

    Returns:
        The markers (NaN = hidden) and the truth.

    Raises:
        MarkerDataError: a setting out of range, naming it and the valid range.
    """
    seconds = _check("seconds", seconds, " s", seconds > 0, "a duration > 0 in s")
    rate = _check("rate", rate, " Hz", rate > 0, "a frame rate > 0 in Hz")
    noise = _check("noise", noise, " m", noise >= 0, "a marker noise std >= 0 in m")
    occlusion = _check("occlusion", occlusion, "", 0 <= occlusion < 1, "a ratio in [0, 1)")
    bursts = _check("bursts", bursts, " /s", bursts >= 0, "a rate >= 0 in bursts per second")
    burst_s = _check("burst_s", burst_s, " s", burst_s > 0, "a burst duration > 0 in s")
    outliers = _check("outliers", outliers, "", 0 <= outliers <= 1, "a probability in [0, 1]")
    swaps = _check("swaps", swaps, " /s", swaps >= 0, "a rate >= 0 in swaps per second")
    speed = _check("speed", speed, "", speed > 0, "a time scale > 0 (1 = normal)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MarkerDataError(f"seed: {seed!r} is not valid; give a non-negative integer")
    n_frames = round(seconds * rate)
    frame_bytes = 8 * (13 * model.n_markers + model.nq + 2 * model.nv) + 2 * model.n_markers  # the arrays built per frame
    if n_frames * frame_bytes > MAX_SIMULATION_BYTES:
        most = MAX_SIMULATION_BYTES / frame_bytes / rate
        raise MarkerDataError(
            f"seconds: {seconds:g} s at {rate:g} Hz is {n_frames:.3g} frames, about {n_frames * frame_bytes / 2**30:.3g} GiB "
            f"in memory; give at most {most:.3g} s"
        )
    if n_frames < 2:
        raise MarkerDataError(f"seconds: {seconds} s at {rate} Hz is {n_frames} frame(s); give at least two frames")
    if swaps > 0 and model.n_markers < 2:
        raise MarkerDataError(f"swaps: the model has {model.n_markers} marker; a label swap needs two, give --swaps 0")
    true_p = model.p.copy() if params is None else np.asarray(params, dtype=float)
    if true_p.shape != model.p.shape or not np.all(np.isfinite(true_p)):
        raise MarkerDataError(
            f"params: shape {true_p.shape} or non-finite values; give {len(model.p)} finite numbers in model order"
            f" ({', '.join(model.params.names[:3])}, ...)"
        )
    settings = dict(
        seconds=seconds, rate=rate, noise=noise, occlusion=occlusion, bursts=bursts, burst_s=burst_s,
        outliers=outliers, swaps=swaps, speed=speed, seed=int(seed),
    )  # fmt: skip
    rng_motion, rng_noise, rng_hide, rng_burst, rng_swap, rng_outlier = (
        np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(6)
    )

    time = np.arange(n_frames) / rate
    q, qd, qdd = _trajectory(model, time, speed, rng_motion)
    n_markers = model.n_markers
    clean = np.empty((n_frames, n_markers, 3))
    saved_p = model.p.copy()
    try:
        model.set_params(true_p)
        for k in range(n_frames):
            clean[k] = model.kinematics(q[k])[0]
    finally:
        model.set_params(saved_p)

    measured = clean + rng_noise.normal(0.0, noise, clean.shape) if noise > 0 else clean.copy()
    hidden = rng_hide.random((n_frames, n_markers)) < occlusion  # by physical marker
    burst_events = _events(rng_burst, bursts, time, burst_s)
    burst_markers = _burst_markers(rng_burst, model, len(burst_events))
    for (first, end), which in zip(burst_events, burst_markers):
        hidden[first:end, which] = True

    # label swaps: label j shows physical marker perm[t, j]
    swap_events = _events(rng_swap, swaps, time, SWAP_S)
    pairs = np.array([rng_swap.choice(n_markers, 2, replace=False) for _ in swap_events], dtype=np.int64).reshape(-1, 2)
    perm = np.tile(np.arange(n_markers), (n_frames, 1))
    for (first, end), (a, b) in zip(swap_events, pairs):
        perm[first:end, [a, b]] = perm[first:end, [b, a]]
    frames = np.arange(n_frames)[:, None]
    measured = measured[frames, perm]
    occluded = hidden[frames, perm]
    swapped = perm != np.arange(n_markers)

    thrown = ~occluded & (rng_outlier.random((n_frames, n_markers)) < outliers)
    direction = rng_outlier.normal(size=(int(thrown.sum()), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    measured[thrown] += direction * rng_outlier.uniform(*OUTLIER_M, (len(direction), 1))
    measured[occluded] = np.nan

    data = MarkerData(time, measured, model.marker_names, rate)
    truth = Truth(
        time=time,
        q=q,
        qd=qd,
        qdd=qdd,
        joints=model.joint_names,
        params=true_p,
        param_names=model.params.names,
        markers_clean=clean,
        labels=model.marker_names,
        occluded=occluded,
        outliers=thrown,
        swapped=swapped,
        swaps=np.hstack([swap_events, pairs]),
        bursts=burst_events,
        burst_markers=burst_markers,
        settings=settings,
    )
    return data, truth


class SimulatedSource:
    """A `MarkerSource` over a simulated recording: iterate (time [s], markers (M, 3) [m]) frames.

    `SimulatedSource(model, seconds=5, occlusion=0.1)` takes `simulate`'s keyword arguments; the
    recording is `data`, the truth `truth`.
    """

    def __init__(self, model: MarkerModel, **settings: Any) -> None:
        self.data, self.truth = simulate(model, **settings)
        self.rate: float = self.data.rate
        self.labels: tuple[str, ...] = self.data.labels

    def __len__(self) -> int:
        return len(self.data)

    def __iter__(self) -> Iterator[tuple[float, Array]]:
        return iter(self.data)


# truth files ----------------------------------------------------------------------------------


def truth_path(markers_path: str | os.PathLike[str]) -> str:
    """The truth file beside a markers file: `trial.c3d` -> `trial.truth.npz`."""
    return os.path.splitext(os.fspath(markers_path))[0] + ".truth.npz"


def write_truth(path: str | os.PathLike[str], truth: Truth) -> None:
    """Write a truth NPZ: DESIGN.md's keys (`TRUTH_KEYS`) plus qdd, labels, the injection masks and events, settings (JSON)."""
    arrays: dict[str, Any] = {  # Any: np.savez's typed allow_pickle keyword would otherwise take the **arrays
        "time": truth.time,
        "q": truth.q,
        "qd": truth.qd,
        "qdd": truth.qdd,
        "joints": np.array(truth.joints, dtype=str),
        "params": truth.params,
        "param_names": np.array(truth.param_names, dtype=str),
        "markers_clean": truth.markers_clean,
        "labels": np.array(truth.labels, dtype=str),
        "occluded": truth.occluded,
        "outliers": truth.outliers,
        "swapped": truth.swapped,
        "swaps": truth.swaps,
        "bursts": truth.bursts,
        "burst_markers": truth.burst_markers,
        "settings": np.array(json.dumps(truth.settings)),
    }
    with atomic_output(os.fspath(path)) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def read_truth(path: str | os.PathLike[str]) -> Truth:
    """Read a truth NPZ written by `write_truth` (or any NPZ with DESIGN.md's keys)."""
    source = os.fspath(path)
    try:
        with np.load(source, allow_pickle=False) as npz:
            content = {key: npz[key] for key in npz.files}
    except (OSError, ValueError) as error:
        raise MarkerDataError(f"{source}: cannot read a truth NPZ ({error})") from None
    missing = [key for key in TRUTH_KEYS if key not in content]
    if missing:
        raise MarkerDataError(f"{source}: truth file lacks {missing}; it needs the keys {list(TRUTH_KEYS)}")
    qd = np.asarray(content["qd"], dtype=float)
    settings = json.loads(str(content["settings"])) if "settings" in content else {}
    return Truth(
        time=np.asarray(content["time"], dtype=float),
        q=np.asarray(content["q"], dtype=float),
        qd=qd,
        qdd=np.asarray(content["qdd"], dtype=float) if "qdd" in content else np.full_like(qd, np.nan),
        joints=tuple(content["joints"].tolist()),
        params=np.asarray(content["params"], dtype=float),
        param_names=tuple(content["param_names"].tolist()),
        markers_clean=np.asarray(content["markers_clean"], dtype=float),
        labels=tuple(content["labels"].tolist()) if "labels" in content else (),
        settings=settings,
        **{key: content.get(key) for key in ("occluded", "outliers", "swapped", "swaps", "bursts", "burst_markers")},
    )
