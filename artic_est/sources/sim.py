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

The motion is in `sim_motion`, `Truth` and its file in `sim_truth`; the cameras, `simulate` and
`SimulatedSource` are here.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import MarkerDataError
from .base import MarkerData
from .sim_motion import _trajectory
from .sim_truth import TRUTH_KEYS, Truth, read_truth, truth_path, write_truth

__all__ = [
    "MAX_SIMULATION_BYTES",
    "OUTLIER_M",
    "SWAP_S",
    "TRUTH_KEYS",
    "SimulatedSource",
    "Truth",
    "read_truth",
    "simulate",
    "truth_path",
    "write_truth",
]

Array = npt.NDArray[np.float64]

SWAP_S = (0.02, 0.2)
"""Duration range of one label swap [s]."""
OUTLIER_M = (0.02, 0.04)
"""Distance range an outlier is thrown [m]."""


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
        raise MarkerDataError(f"swaps: the model has {model.n_markers} marker; a label swap needs two, give `swaps=0`")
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
