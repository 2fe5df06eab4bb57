"""JerkEKF speed: the paper's 480 Hz frame cycle, its cost against DOF, and a 10-minute offline run.

cycle      one 480 Hz marker frame = two 1 kHz `ekf.predict` + one `ekf.step` (the paper's cycle:
           predictions at t_prev + 1 ms and + 2 ms, the update at the frame's t = t_prev + 2.083 ms),
           on simulated frames (3 mm noise, 10 % occlusion) replayed in order. Goals: index finger
           <= 25 µs, 26-DOF ~30-marker hand <= 150 µs.
numpy      the same cycle by a straightforward numpy EKF on the index finger (dense F and Q,
           cached per dt; H with zero qd/qdd blocks, full innovation matrix S, np.linalg.solve,
           Joseph form), with the same fast kinematics: the filter algebra is the difference.
parts      where a cycle's time goes: each kernel and Pinocchio call of a cycle timed alone at a
           live filter state; the remainder is Python glue in JerkEKF.
consider   the same cycle by `ParameterEKF` (the model's parameters in the state: consider, and
           refine), beside the plain JerkEKF's, their runs interleaved (plain, consider, refine, plain,
           ...), on the index finger and the hand plugin; the parameter covariance diagonal at a tenth
           of the prior std (as a calibration leaves it; its values change the cost only through the
           markers gated).
           `--consider-only` runs this alone (e.g. against an older checkout on PYTHONPATH: the
           ratio of two versions, run alternately).
sweep      the cycle on fixed-base chains of 4 to 26 DOF (DOF + 3 markers).
offline    N minutes of 480 Hz index-finger data through `track_recording(smooth=True)`, then the
           same as `filter_recording(record=True)` + `rts_smooth` timed apart. Goal: 10 min <= 20 s.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numba
import numpy as np

import artic_est.tracking.ekf as ekf_module
from artic_est.body.model import MarkerModel
from artic_est.kernels import jerk_transition
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.parameter_ekf import ParameterEKF
from artic_est.tracking.recording import filter_recording, smoothed_track, track_recording, tracking_errors
from artic_est.tracking.smoother import rts_smooth

import scenes
from timing import Replay, Stats, command_line, compare, measure, save, table


class NumpyEKF:
    """A textbook EKF on [q, qd, qdd] for a model with nq == nv: dense matrices, full S, np.linalg.solve.

    Starts from a JerkEKF's state (so it skips the IK start); no gating, no joint limits.
    """

    def __init__(self, model, start: JerkEKF) -> None:
        self.model, self.nv = model, model.nv
        self.x = np.concatenate([start.q, start.va])
        self.p = start.cov.copy()
        self.t = start.time
        self.r_diag = np.repeat(model.marker_std**2, 3)
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def _transition(self, dt: float):
        key = round(dt, 12)
        if key not in self._fq:
            f, q = jerk_transition(dt)
            self._fq[key] = (np.kron(f, np.eye(self.nv)), np.kron(q, np.diag(self.model.jerk_psd)))
        return self._fq[key]

    def predict(self, t: float) -> np.ndarray:
        f, q = self._transition(t - self.t)
        self.x = f @ self.x
        self.p = f @ self.p @ f.T + q
        self.t = t
        return self.x[: self.nv]

    def step(self, t: float, frame: np.ndarray) -> np.ndarray:
        self.predict(t)
        nv = self.nv
        positions, jac = self.model.kinematics(self.x[:nv])
        visible = ~np.isnan(frame).any(axis=1)
        rows = np.repeat(visible, 3)
        h = np.zeros((int(rows.sum()), 3 * nv))  # (3k, 3nv)
        h[:, :nv] = jac.reshape(-1, nv)[rows]
        r = (frame - positions).reshape(-1)[rows]
        big_r = np.diag(self.r_diag[rows])
        s = h @ self.p @ h.T + big_r  # (3k, 3k)
        k = np.linalg.solve(s, h @ self.p).T  # (3nv, 3k), S symmetric
        self.x = self.x + k @ r
        i_kh = np.eye(3 * nv) - k @ h
        self.p = i_kh @ self.p @ i_kh.T + k @ big_r @ k.T  # Joseph form: stays symmetric PD
        return self.x[:nv]


def recording(model, seconds: float = 10.0, occlusion: float = 0.1, seed: int = 0):
    data, truth = simulate(model, seconds=seconds, rate=480, noise=0.003, occlusion=occlusion, seed=seed)
    return data, truth


def bench_cycle(model, args, filt=None) -> Stats:
    data, _ = recording(model)
    replay = Replay(filt or JerkEKF(model), data.times, data.markers)
    return measure(replay.cycle, calls=args.calls, runs=args.runs, warmup=args.warmup)


MODEL_CALLS = ("kinematics", "integrate", "difference", "clip")


def kernel_names() -> list[str]:
    """The compiled (numba) kernels artic_est.tracking.ekf calls; they may mutate their array arguments."""
    return [name for name, obj in vars(ekf_module).items() if isinstance(obj, numba.core.registry.CPUDispatcher)]


def capture_cycle(filt: JerkEKF, replay: Replay) -> dict[str, list[tuple[tuple, dict]]]:
    """The arguments (positional, keyword) of every kernel, model and _estimate call one cycle makes (arrays copied)."""
    calls: dict[str, list[tuple[tuple, dict]]] = {}

    def spy(name, fn):
        def wrapper(*args, **kwargs):
            copied = lambda a: a.copy() if isinstance(a, np.ndarray) else a  # noqa: E731
            calls.setdefault(name, []).append((tuple(map(copied, args)), {k: copied(v) for k, v in kwargs.items()}))
            return fn(*args, **kwargs)

        return wrapper

    originals = {name: getattr(ekf_module, name) for name in kernel_names()}
    for name, fn in originals.items():
        setattr(ekf_module, name, spy(name, fn))
    for name in MODEL_CALLS:
        setattr(filt.model, name, spy(f"model.{name}", getattr(filt.model, name)))
    filt._estimate = spy("JerkEKF._estimate", filt._estimate)
    try:
        replay.cycle()
    finally:
        for name, fn in originals.items():
            setattr(ekf_module, name, fn)
        for name in MODEL_CALLS:
            delattr(filt.model, name)
        del filt._estimate
    return calls


def bench_parts(model, args, cycle_us: float) -> list[list]:
    """Median µs of each call one cycle makes, replayed alone with its captured arguments; the rest is Python glue.

    Every numba kernel artic_est.tracking.ekf calls is captured. Kernels may mutate their arrays, so these
    are restored before each call (the copy is timed apart and subtracted).
    """
    data, _ = recording(model)
    filt = JerkEKF(model)
    replay = Replay(filt, data.times, data.markers)
    for _ in range(500):
        replay.cycle()
    calls = capture_cycle(filt, replay)
    kw = dict(calls=args.calls, runs=args.runs, warmup=args.warmup)
    rows = []
    for name, captured in calls.items():
        saved, saved_kw = captured[-1]
        if not name.startswith(("model.", "JerkEKF.")):
            fn = getattr(ekf_module, name)
            work = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in saved)
            pairs = [(w, a) for w, a in zip(work, saved) if isinstance(a, np.ndarray)]

            def restore(pairs=pairs):
                for w, a in pairs:
                    np.copyto(w, a)

            us = measure(lambda fn=fn, work=work, restore=restore: (restore(), fn(*work)), **kw).median_us
            us -= measure(restore, **kw).median_us
            label = f"kernel {name}"
        elif name.startswith("model."):
            fn = getattr(model, name.split(".")[1])
            us = measure(lambda fn=fn, saved=saved: fn(*saved), **kw).median_us
            label = name
        else:
            us = measure(lambda saved=saved, saved_kw=saved_kw: JerkEKF._estimate(filt, *saved, **saved_kw), **kw).median_us
            label = name
        rows.append([label, len(captured), us, len(captured) * us, 100 * len(captured) * us / cycle_us])
    parts_us = sum(r[3] for r in rows)
    rows.append(["Python glue (cycle - parts)", "", "", cycle_us - parts_us, 100 * (cycle_us - parts_us) / cycle_us])
    rows.append(["whole cycle (median)", "", "", cycle_us, 100.0])
    return rows


def measure_interleaved(fns: dict[str, Callable[[], object]], args) -> dict[str, Stats]:
    """`measure` of each fn, one run of each in turn (a, b, c, a, b, ...): the machine's drift falls on all alike.

    The Stats combine the runs: median, p95, p99 and mean are the median of the runs' own, best_us
    and spread_us those of the run medians.
    """
    runs: dict[str, list[Stats]] = {name: [] for name in fns}
    for fn in fns.values():
        measure(fn, calls=1, runs=1, warmup=args.warmup)
    for _ in range(args.runs):
        for name, fn in fns.items():
            runs[name].append(measure(fn, calls=args.calls, runs=1, warmup=0))
    out = {}
    for name, stats in runs.items():
        medians = [s.median_us for s in stats]
        out[name] = Stats(
            float(np.median(medians)),
            float(np.median([s.p95_us for s in stats])),
            float(np.median([s.p99_us for s in stats])),
            float(np.median([s.mean_us for s in stats])),
            min(medians),
            max(medians) - min(medians),
            sum(s.n for s in stats),
        )
    return out


def bench_consider(models: list[tuple[str, MarkerModel]], args) -> tuple[dict[str, Stats], list[list]]:
    """The frame cycle of JerkEKF, ParameterEKF(consider) and ParameterEKF(refine) per model, interleaved."""
    results: dict[str, Stats] = {}
    rows = []
    for name, model in models:
        data, _ = recording(model)
        covariance = np.diag((0.1 * model.params.std) ** 2)
        filters = {
            "plain": JerkEKF(model),
            "consider": ParameterEKF(model, covariance=covariance),
            "refine": ParameterEKF(model, covariance=covariance, refine=True),
        }
        replays = {f"{name}/interleaved_{key}_cycle": Replay(filt, data.times, data.markers).cycle for key, filt in filters.items()}
        stats = measure_interleaved(replays, args)
        results.update(stats)
        plain, consider, refine = (stats[f"{name}/interleaved_{key}_cycle"].median_us for key in filters)
        size = f"{model.nv}/{model.n_markers}/{len(filters['consider'].free)}"
        rows.append([name, size, plain, consider, refine, consider / plain, refine / plain])
    return results, rows


def print_consider(models: list[tuple[str, MarkerModel]], args) -> dict[str, Stats]:
    """`bench_consider`'s table, printed; returns its Stats."""
    results, rows = bench_consider(models, args)
    print("### The model's parameters in the filter: consider and refine (ParameterEKF), interleaved with the plain cycle\n")
    headers = ["case", "nv/M/P_free", "plain µs", "consider µs", "refine µs", "consider / plain", "refine / plain"]
    print(table(headers, rows) + "\n")
    return results


def bench_offline(minutes: float, seed: int) -> tuple[list[list], dict]:
    model = scenes.index_finger()
    t0 = time.perf_counter()
    data, truth = recording(model, seconds=60 * minutes, seed=seed)
    sim_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    filtered, smoothed = track_recording(model, data, smooth=True)
    total_s = time.perf_counter() - t0
    del filtered, smoothed
    t0 = time.perf_counter()
    filtered, filt = filter_recording(model, data, record=True)
    filter_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    smooth = rts_smooth(model, filt.history)
    rts_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    smoothed = smoothed_track(model, smooth, filtered)
    assemble_s = time.perf_counter() - t0
    window = truth.time >= 0.5
    rmse = {}
    for name, track in (("filter", filtered), ("smoother", smoothed)):
        err = tracking_errors(model, track, truth.time, truth.q)[window[: len(track)]]
        rmse[name] = np.degrees(np.sqrt((err**2).mean(axis=0))).round(3).tolist()
    n = len(data)
    rows = [
        ["simulate (not counted)", sim_s, 1e6 * sim_s / n],
        ["track_recording(smooth=True)", total_s, 1e6 * total_s / n],
        ["  filter_recording(record=True)", filter_s, 1e6 * filter_s / n],
        ["  rts_smooth", rts_s, 1e6 * rts_s / n],
        ["  smoothed_track", assemble_s, 1e6 * assemble_s / n],
    ]
    return rows, {"frames": n, "rmse_deg": rmse, "total_s": total_s, "filter_s": filter_s, "rts_s": rts_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=3000, help="timed cycles per run")
    parser.add_argument("--runs", type=int, default=5, help="runs (their median spread shows the noise)")
    parser.add_argument("--warmup", type=int, default=500, help="untimed cycles first")
    parser.add_argument("--no-sweep", action="store_true", help="skip the DOF sweep")
    parser.add_argument("--consider-only", action="store_true", help="only the consider / refine cycles beside the plain one")
    parser.add_argument("--offline-minutes", type=float, default=10.0, help="minutes of 480 Hz data offline (0: skip)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed of the offline run")
    parser.add_argument("--save", metavar="OUT.json", help="write the results as JSON")
    parser.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"), help="compare two saved runs and exit")
    args = parser.parse_args()
    if args.compare:
        print(compare(*args.compare))
        return
    print(f"`{command_line()}`\n")

    finger = scenes.index_finger()
    hands = scenes.hand_scenes()
    if args.consider_only:
        results = print_consider([("index_finger", finger)] + hands[:1], args)
        if args.save:
            save(args.save, results)
        return
    results = {}
    results["index_finger/cycle"] = bench_cycle(finger, args)
    start = JerkEKF(finger)
    data, _ = recording(finger)
    start.step(0.0, data.markers[0])
    results["index_finger/numpy_ekf"] = bench_cycle(finger, args, NumpyEKF(finger, start))
    for name, model in hands:
        results[f"{name}/cycle"] = bench_cycle(model, args)
    goals = {"index_finger/cycle": 25.0, "hand_gen/cycle": 150.0, "hand_plugin/cycle": 150.0}
    ours = results["index_finger/cycle"].median_us
    rows = []
    for key, s in results.items():
        model = finger if key.startswith("index") else dict(hands)[key.split("/")[0]]
        rows.append([key, f"{model.nv}/{model.n_markers}", s.median_us, s.best_us, s.p95_us, s.p99_us, goals.get(key, "")])
    print("### Frame cycle (2 predictions + 1 update)\n")
    print(table(["case", "nv/M", "median µs", "best run µs", "p95 µs", "p99 µs", "goal µs"], rows))
    numpy_us = results["index_finger/numpy_ekf"].median_us
    print(f"\nnumpy EKF / JerkEKF on the index finger (median): {numpy_us / ours:.2f}×\n")

    print("### Where a cycle goes (each call timed alone, median)\n")
    for name, model in [("index_finger", finger)] + hands:
        print(f"{name} (nv {model.nv}, {model.n_markers} markers)\n")
        rows = bench_parts(model, args, results[f"{name}/cycle"].median_us)
        print(table(["part", "calls per cycle", "µs per call", "µs per cycle", "% of cycle"], rows) + "\n")

    results |= print_consider([("index_finger", finger)] + hands[:1], args)

    if not args.no_sweep:
        rows = []
        for n in scenes.DOF_SWEEP:
            model = scenes.chain(n)
            s = bench_cycle(model, args)
            results[f"chain{n}/cycle"] = s
            rows.append([n, model.n_markers, s.median_us, s.best_us, s.p95_us, s.p99_us])
        print("### Cost against DOF (fixed-base chains)\n")
        print(table(["DOF", "markers", "median µs", "best run µs", "p95 µs", "p99 µs"], rows) + "\n")

    extra = {}
    if args.offline_minutes > 0:
        rows, extra = bench_offline(args.offline_minutes, args.seed)
        print(f"### Offline: {args.offline_minutes:g} min of 480 Hz index finger ({extra['frames']} frames, 10 % occlusion)\n")
        print(table(["stage", "s", "µs per frame"], rows))
        print(f"\nRMSE per joint after 0.5 s [deg]: filter {extra['rmse_deg']['filter']}, smoother {extra['rmse_deg']['smoother']}\n")
    if args.save:
        save(args.save, results, extra)


if __name__ == "__main__":
    main()
