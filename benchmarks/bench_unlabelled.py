"""Unlabelled markers labelled by the filter (`artic_est.tracking.labelling`): accuracy and speed against labels.

On simulated recordings (3 mm noise, 10 % occlusion) of the index finger and the hand plugin:

labelled    the JerkEKF given the true labels: the baseline.
shuffled    every label dropped and the points shuffled every frame (`LabellingFilter`, no hint).
strays      the same with 2 stray points per frame (uniform within 2 cm of the markers' box).
swaps       label swaps (3 per second, 20-200 ms each): the plain filter on the swapped labels, and
            `--relabel` (labels a hint, re-matched each frame).

Accuracy: joint RMSE against the truth per case, its ratio to the labelled run (goal ≤ 1.1) over the
frames from 0.2 s after the unlabelled start (which waits for a labelling it is sure of; its time is
reported), and the assignment error rate once started (visible markers given a wrong point or none,
and stray points given a marker, over visible markers). Speed: the paper's 480 Hz cycle (two 1 kHz predictions + one update) with the
labelling, median µs against the labelled cycle measured in the same run (goals: finger ≤ 40 µs, hand
≤ 250 µs).

    python benchmarks/bench_unlabelled.py [--seconds 20] [--seeds 3] [--save out.json]
"""

from __future__ import annotations

import argparse

import numpy as np

from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.labelling import LabellingFilter

import scenes
from timing import Replay, Stats, command_line, measure, save, table

STRAYS = 2
SWAPS_PER_S = 3.0


def unlabelled_points(markers: np.ndarray, strays: int, rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per frame the visible points shuffled, with `strays` extra points: (points (K, 3), true marker per point (K,), -1 = stray)."""
    points, owners = [], []
    for frame in markers:
        seen = np.flatnonzero(~np.isnan(frame[:, 0]))
        lo, hi = np.nanmin(frame, axis=0) - 0.02, np.nanmax(frame, axis=0) + 0.02
        p = np.vstack([frame[seen], rng.uniform(lo, hi, (strays, 3))])
        owner = np.concatenate([seen, np.full(strays, -1)])
        order = rng.permutation(len(p))
        points.append(np.ascontiguousarray(p[order]))
        owners.append(owner[order])
    return points, owners


def swapped_owners(n_frames: int, n_markers: int, swaps: np.ndarray) -> np.ndarray:
    """True marker of each labelled column per frame (T, M) under the simulation's swap events (first, end, i, j)."""
    owner = np.tile(np.arange(n_markers), (n_frames, 1))
    for first, end, i, j in swaps:
        owner[first:end, [i, j]] = owner[first:end, [j, i]]
    return owner


SETTLE_S = 0.2  # after the later start of the two compared runs


def rmse_deg(model, qs: np.ndarray, truth, first: int = 0) -> np.ndarray:
    """Joint RMSE (n joints,) [deg] of configurations qs (T, nq) against the truth, from frame `first` on."""
    errors = np.array([model.difference(t, q) for t, q in zip(truth.q[first:], qs[first:])])
    index = [model.joint_tangent_index(name) for name in model.joint_names]
    return np.degrees(np.sqrt(np.mean(errors[:, index] ** 2, axis=0)))


def run_labelled(model, times, frames) -> np.ndarray:
    ekf = JerkEKF(model)
    return np.array([ekf.step(t, f).q for t, f in zip(times, frames)])


def run_labeller(model, times, frames, owners, hint: bool) -> tuple[np.ndarray, float, int]:
    """Configurations (T, nq), the assignment error rate once started, and the first frame compared (start + SETTLE_S)."""
    labeller = LabellingFilter(JerkEKF(model), hint=hint)
    qs, wrong, visible, start = [], 0, 0, None
    for k, (t, f, owner) in enumerate(zip(times, frames, owners)):
        qs.append(labeller.step(t, f).q)
        if not labeller.ekf.initialized:
            continue  # the start waits for a labelling it is sure of
        start = k if start is None else start
        given = labeller.marker_point
        if hint:  # a labelled frame: a missing marker's row is no point
            owner = np.where(np.isnan(f[:, 0]), -1, owner)
        truly = np.full(model.n_markers, -1)
        truly[owner[owner >= 0]] = np.flatnonzero(owner >= 0)
        visible += int(np.count_nonzero(truly >= 0))
        wrong += int(np.count_nonzero((given != truly) & ((truly >= 0) | (given >= 0))))
    first = int(np.searchsorted(times, times[start or 0] + SETTLE_S))
    return np.array(qs), wrong / max(visible, 1), first


class LabelledReplay(Replay):
    """The paper's cycle through a LabellingFilter, from the frame its start search took (it may wait for a sure one)."""

    def __init__(self, labeller: LabellingFilter, times: np.ndarray, points: list[np.ndarray]) -> None:
        self.filt, self.markers = labeller, points
        self.period, self.k, self.t = times[1] - times[0], 0, 0.0
        labeller.step(0.0, points[0])
        while not labeller.ekf.initialized:
            self.k += 1
            self.t = self.k * self.period
            labeller.step(self.t, points[self.k])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--save", metavar="JSON")
    args = parser.parse_args()
    results: dict[str, Stats] = {}
    extra: dict = {}
    rows = []
    for body, model in (("index finger", scenes.index_finger()), ("hand plugin", scenes.hand())):
        ratios: dict[str, list[float]] = {"shuffled": [], "strays": [], "swaps, plain": [], "swaps, relabel": []}
        error_rates: dict[str, list[float]] = {"shuffled": [], "strays": [], "swaps, relabel": []}
        starts: dict[str, list[float]] = {"shuffled": [], "strays": []}
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            data, truth = simulate(model, seconds=args.seconds, rate=480, noise=0.003, occlusion=0.1, seed=seed)
            labelled = run_labelled(model, data.times, data.markers)
            for case, strays in (("shuffled", 0), ("strays", STRAYS)):
                points, owners = unlabelled_points(data.markers, strays, rng)
                qs, rate, first = run_labeller(model, data.times, points, owners, hint=False)
                ratios[case].append(float(np.max(rmse_deg(model, qs, truth, first) / rmse_deg(model, labelled, truth, first))))
                error_rates[case].append(rate)
                starts[case].append(float(data.times[first] - SETTLE_S))
            swapped, swap_truth = simulate(model, seconds=args.seconds, rate=480, noise=0.003, occlusion=0.1, swaps=SWAPS_PER_S, seed=seed)
            owner = swapped_owners(len(swapped), model.n_markers, swap_truth.swaps)
            unswapped = np.take_along_axis(swapped.markers, np.argsort(owner, axis=1)[:, :, None], axis=1)
            base_swap = rmse_deg(model, run_labelled(model, swapped.times, unswapped), swap_truth)
            plain = rmse_deg(model, run_labelled(model, swapped.times, swapped.markers), swap_truth)
            ratios["swaps, plain"].append(float(np.max(plain / base_swap)))
            qs, rate, _ = run_labeller(model, swapped.times, swapped.markers, owner, hint=True)
            ratios["swaps, relabel"].append(float(np.max(rmse_deg(model, qs, swap_truth) / base_swap)))
            error_rates["swaps, relabel"].append(rate)
        data, _ = simulate(model, seconds=5.0, rate=480, noise=0.003, occlusion=0.1, seed=0)
        points, _ = unlabelled_points(data.markers, STRAYS, np.random.default_rng(0))
        labelled = measure(Replay(JerkEKF(model), data.times, data.markers).cycle)
        assigned = measure(LabelledReplay(LabellingFilter(JerkEKF(model)), data.times, points).cycle)
        results[f"{body}: labelled cycle"], results[f"{body}: unlabelled cycle"] = labelled, assigned
        for case, values in ratios.items():
            rate = error_rates.get(case)
            start = f", started by {max(starts[case]):.2f} s" if case in starts else ""
            rows.append([body, case, f"{min(values):.2f}-{max(values):.2f}{start}", "-" if rate is None else f"{100 * max(rate):.2f} %"])
        rows.append([body, f"cycle with {STRAYS} strays", f"{assigned.median_us:.1f} µs (labelled {labelled.median_us:.1f}, "
                     f"{assigned.median_us / labelled.median_us:.2f}×)", f"p99 {assigned.p99_us:.0f} µs"])  # fmt: skip
        extra[body] = {"ratios": ratios, "error_rates": error_rates, "start_s": starts}
    print(command_line())
    print(table(["body", "case", "worst-joint RMSE / labelled (range over seeds)", "assignment errors (worst)"], rows))
    if args.save:
        save(args.save, results, extra)


if __name__ == "__main__":
    main()
