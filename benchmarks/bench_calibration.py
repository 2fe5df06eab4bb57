"""Calibration accuracy and speed: the paper's Fig. 3 experiment on the index finger, and how it scales.

Accuracy: one subject (a fixed truth: phalanx lengths 10-20 % off the plugin's prior, marker
offsets ~4 mm off, the base a few mm / degrees off), `--reps` recordings of `--frames` random
poses inside the joint limits with `--noise` Gaussian marker noise, each calibrated from the
plugin's prior. Per identifiable parameter (not prior-decided in most repetitions): the RMS error
over the repetitions beside the Cramér-Rao floor, sqrt of the mean over the repetitions of
diag((I + P)^-1), I the Fisher information at the truth for the same poses (poses eliminated),
P the prior's. Goal: error <= 1.2 x floor.

Speed: the wall time of `calibrate` (frame seeding, solve, covariance, identifiability) for 20
frames (goal <= 0.2 s; the paper: under 60 s in MATLAB) and for `--large` frame counts
(goal <= 10 s at 2,000), with the error of the lengths there.

Whole recordings (`--recordings N ...`, default 200, 2,000 and 10,000 frames): a recording of N frames
at 480 Hz of the same subject (10 % occlusion), calibrated with `frames="all"` (the joint solve on
200 frames, then the parameters maximising the jerk-model filter's likelihood of every frame);
per identifiable parameter the RMS error over the repetitions and its mean (the bias) against the
per-frame Cramér-Rao floor of those N frames (the bias with its standard error over the runs), and
the runs whose worst error passes 5 floors (a heavy tail). Goals: RMS <= 1.2 x floor, |mean| <= 0.3 x
floor at 2,000 frames; 10,000 frames in <= 20 s.

BLAS threads are set to 1 (OPENBLAS_NUM_THREADS, unless already set): the matrices are small,
and threads only add waits on a busy machine.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402

from artic_est.body.model import MarkerModel  # noqa: E402
from artic_est.calibration import calibrate  # noqa: E402
from artic_est.calibration.identifiability import frame_information  # noqa: E402
from artic_est.calibration.recording import TUNE_SECONDS  # noqa: E402
from artic_est.calibration.subjects import perturbed_subject  # noqa: E402
from artic_est.sources import simulate  # noqa: E402
from artic_est.tracking.recording import track_recording, tune_jerk_psd  # noqa: E402

from timing import save_json  # noqa: E402


def experiment(model: MarkerModel, truth: np.ndarray, frames: int, reps: int, noise: float, seed: int) -> dict:
    """`reps` calibrations of `frames` random poses: estimates, times, Cramér-Rao variances, prior-decided flags."""
    true_model = model.with_params(truth)
    free = model.params.std > 0
    prior_info = np.diag(1.0 / model.params.std[free] ** 2)
    estimates, times, floors, flags, iterations = [], [], [], [], []
    for r in range(reps):
        rng = np.random.default_rng(seed + 1 + r)
        qs = np.array([true_model.random_configuration(rng, 0.05) for _ in range(frames)])
        clean = np.array([true_model.positions(q) for q in qs])
        result = calibrate(model, clean + rng.normal(0.0, noise, clean.shape), frames=np.arange(frames))
        information = frame_information(true_model, truth, qs)[np.ix_(free, free)]
        floor = np.zeros(len(truth))
        floor[free] = np.diag(np.linalg.inv(information + prior_info))
        estimates.append(result.params)
        times.append(result.solver_s)
        floors.append(floor)
        flags.append(result.prior_decided)
        iterations.append(result.iterations)
    return {
        "estimates": np.array(estimates),
        "times": np.array(times),
        "floor_var": np.array(floors),
        "prior_decided": np.array(flags),
        "iterations": np.array(iterations),
    }


def recording_experiment(model: MarkerModel, truth: np.ndarray, frames: int, reps: int, noise: float, seed: int) -> dict:
    """`reps` whole-recording calibrations of `frames` frames at 480 Hz (the same dict as `experiment`)."""
    true_model = model.with_params(truth)
    free = model.params.std > 0
    prior_info = np.diag(1.0 / model.params.std[free] ** 2)
    estimates, times, floors, flags, gains = [], [], [], [], []
    for r in range(reps):
        data, run = simulate(model, seconds=frames / 480.0, rate=480.0, noise=noise, occlusion=0.1, seed=seed + 1 + r, params=truth)
        result = calibrate(model, data.markers, frames="all", times=data.times)
        seen = ~np.isnan(data.markers).any(axis=2)
        information = frame_information(true_model, truth, run.q[: len(data)], seen)[np.ix_(free, free)]
        floor = np.zeros(len(truth))
        floor[free] = np.diag(np.linalg.inv(information + prior_info))
        estimate = result.params.copy()
        estimate[model.params.base] = np.nan  # the base is re-expressed about the start's pose: compared in the table without it
        estimates.append(estimate)
        times.append(result.solver_s)
        floors.append(floor)
        flags.append(result.prior_decided)
        tuned, _ = tune_jerk_psd(result.model, data.head(TUNE_SECONDS))  # the objective, at the fit and at the truth
        at_truth = model.with_params(truth, jerk_psd=tuned.config.jerk_psd, marker_std=tuned.config.marker_std)  # the
        gains.append(track_recording(tuned, data, consider=False)[0].log_likelihood  # truth's base is the config's, not the fit's
                     - track_recording(at_truth, data, consider=False)[0].log_likelihood)
    return {"estimates": np.array(estimates), "times": np.array(times), "floor_var": np.array(floors), "prior_decided": np.array(flags),
            "likelihood_gain": np.array(gains)}


def summarise(model: MarkerModel, truth: np.ndarray, run: dict) -> list[dict]:
    """Per free parameter: RMS error, Cramér-Rao floor, their ratio, identifiable or not."""
    rows = []
    errors = run["estimates"] - truth
    for k, name in enumerate(model.params.names):
        if model.params.std[k] == 0:
            continue
        if np.isnan(errors[:, k]).any():
            continue
        rms = float(np.sqrt(np.mean(errors[:, k] ** 2)))
        bias = float(np.mean(errors[:, k]))
        bias_se = float(np.std(errors[:, k], ddof=1) / np.sqrt(len(errors))) if len(errors) > 1 else np.nan
        floor = float(np.sqrt(np.mean(run["floor_var"][:, k])))
        identifiable = bool(np.mean(run["prior_decided"][:, k]) <= 0.5)
        rows.append({"parameter": name, "unit": model.params.units[k], "rms": rms, "bias": bias, "floor": floor,
                     "ratio": rms / floor, "bias_ratio": bias / floor, "bias_se_ratio": bias_se / floor,
                     "identifiable": identifiable})
    return rows


OUTLYING_FLOORS = 5.0  # a run whose worst identifiable error passes this many floors is listed


def outlying_runs(model: MarkerModel, truth: np.ndarray, run: dict, rows: list[dict]) -> list[tuple[int, str, float]]:
    """(run, parameter, error / floor) of each run whose worst error passes OUTLYING_FLOORS floors, over the
    identifiable parameters of `summarise`'s rows."""
    names = [r["parameter"] for r in rows if r["identifiable"]]
    keep = [model.params.names.index(n) for n in names]
    z = (run["estimates"][:, keep] - truth[keep]) / np.array([r["floor"] for r in rows if r["identifiable"]])
    worst = np.argmax(np.abs(z), axis=1)
    return [(r, names[k], float(z[r, k])) for r, k in enumerate(worst) if abs(z[r, k]) > OUTLYING_FLOORS]


def scale(unit: str) -> tuple[float, str]:
    return (1000.0, "mm") if unit == "m" else (np.degrees(1.0), "deg")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=100, help="repetitions of the accuracy experiment (default 100; 0 to skip)")
    parser.add_argument("--frames", type=int, default=20, help="frames per calibration (default 20)")
    parser.add_argument("--noise", type=float, default=0.003, metavar="M", help="marker noise std in m (default 0.003)")
    parser.add_argument(
        "--large", type=int, nargs="*", default=[200, 2000], metavar="N", help="frame counts of the scaling runs (default 200 2000)"
    )
    parser.add_argument("--large-reps", type=int, default=3, help="repetitions of each scaling run (default 3)")
    parser.add_argument("--recordings", type=int, nargs="*", default=[200, 2000, 10000], metavar="N",
                        help="frame counts of the whole-recording runs (default 200 2000 10000; none to skip)")
    parser.add_argument("--recording-reps", type=int, default=3, help="repetitions of each whole-recording run (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--save", metavar="OUT.json", help="write the results as JSON")
    args = parser.parse_args()

    model = MarkerModel.from_plugin("index_finger")
    truth = perturbed_subject(model, np.random.default_rng(args.seed))  # lengths 10-20 % off, offsets ~4 mm, base ~5 mm / ~3 deg
    warm_up = np.array([model.positions(model.random_configuration(np.random.default_rng(1))) for _ in range(20)])
    calibrate(model, warm_up)  # warm-up (numba)

    print(f"`python benchmarks/{os.path.basename(__file__)} {shlex.join(sys.argv[1:])}`\n")
    times, scaling = {}, {}
    if args.reps > 0:
        run = experiment(model, truth, args.frames, args.reps, args.noise, args.seed)
        scaling[args.frames] = rows = summarise(model, truth, run)
        times[args.frames] = run["times"]
        print(f"Index finger, {args.reps} repetitions x {args.frames} frames, {1000 * args.noise:g} mm noise: "
              f"RMS error against the Cramér-Rao floor (goal <= 1.2 x floor for every identifiable parameter)\n")
        print("| parameter | RMS error | C-R floor | ratio | |")
        print("|---|---:|---:|---:|---|")
        for row in rows:
            factor, unit = scale(row["unit"])
            note = "" if row["identifiable"] else "prior-decided (excluded)"
            print(f"| {row['parameter']} | {factor * row['rms']:.2f} {unit} | {factor * row['floor']:.2f} {unit} | "
                  f"{row['ratio']:.2f} | {note} |")
        identifiable = [r for r in rows if r["identifiable"]]
        worst = max(identifiable, key=lambda r: r["ratio"])
        met = sum(r["ratio"] <= 1.2 for r in identifiable)
        print(f"\nworst identifiable ratio {worst['ratio']:.2f} ({worst['parameter']}); {met} of {len(identifiable)} within "
              f"1.2 x floor; median ratio {np.median([r['ratio'] for r in identifiable]):.2f}")
    for n in args.large:
        big = experiment(model, truth, n, args.large_reps, args.noise, args.seed + 10_000 * n)
        times[n] = big["times"]
        scaling[n] = summarise(model, truth, big)
    if times:
        print("\nSolve time (`calibrate` wall time: seeding, solve, covariance, identifiability) and length errors\n")
        print("| frames | runs | median s | max s | pip_flex.length RMS / floor | dip_flex.length RMS / floor | worst ratio |")
        print("|---:|---:|---:|---:|---:|---:|---:|")
    for n, t in times.items():
        table_rows = scaling[n]
        lengths = {r["parameter"]: r for r in table_rows}
        cells = [f"{1000 * lengths[k]['rms']:.2f} / {1000 * lengths[k]['floor']:.2f} mm" for k in ("pip_flex.length", "dip_flex.length")]
        worst_n = max(r["ratio"] for r in table_rows if r["identifiable"])
        print(f"| {n} | {len(t)} | {np.median(t):.3f} | {np.max(t):.3f} | {cells[0]} | {cells[1]} | {worst_n:.2f} |")
    recordings = {}
    for n in args.recordings:
        recordings[n] = recording_experiment(model, truth, n, args.recording_reps, args.noise, args.seed + 20_000 * n)
    if recordings:
        print("\nWhole recordings (`frames=\"all\"`, 480 Hz, 10 % occlusion): per identifiable length and offset, "
              "RMS error / floor (the worst, and pooled: the root mean square of the ratios) and mean error (bias) / floor "
              "± its standard error over the runs\n")
        print("| frames | runs | median s | worst RMS / floor | pooled RMS / floor | worst |bias| / floor "
              "| pip_flex.length RMS / floor | dip_flex.length RMS / floor |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for n, run_n in recordings.items():
            table_rows = [r for r in summarise(model, truth, run_n) if r["identifiable"]]
            lengths = {r["parameter"]: r for r in table_rows}
            cells = [
                f"{1000 * lengths[k]['rms']:.2f} / {1000 * lengths[k]['floor']:.2f} mm" for k in ("pip_flex.length", "dip_flex.length")
            ]
            worst = max(table_rows, key=lambda r: r["ratio"])
            worst_bias = max(table_rows, key=lambda r: abs(r["bias_ratio"]))
            pooled = np.sqrt(np.mean([r["ratio"] ** 2 for r in table_rows]))
            print(f"| {n} | {len(run_n['times'])} | {np.median(run_n['times']):.1f} | {worst['ratio']:.2f} ({worst['parameter']}) | "
                  f"{pooled:.2f} | {abs(worst_bias['bias_ratio']):.2f} ± {worst_bias['bias_se_ratio']:.2f} "
                  f"({worst_bias['parameter']}) | {cells[0]} | {cells[1]} |")
            scaling[f"recording_{n}"] = summarise(model, truth, run_n)
            times[f"recording_{n}"] = run_n["times"]
        for n, run_n in recordings.items():  # the runs behind a heavy tail: one recording can carry a row's worst RMS
            for r, name, z in outlying_runs(model, truth, run_n, scaling[f"recording_{n}"]):
                print(f"{n} frames, run {r}: {name} {z:+.1f} floors (worst of the run; beyond {OUTLYING_FLOORS:g}); the filter's "
                      f"log-likelihood of the recording at the fit minus at the truth {run_n['likelihood_gain'][r]:+.1f}")
    print(f"\n{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")

    if args.save:
        save_json(args.save, {"accuracy": scaling.get(args.frames, []), "times_s": {str(n): t.tolist() for n, t in times.items()},
                              "scaling": {str(n): r for n, r in scaling.items()}})  # fmt: skip


if __name__ == "__main__":
    main()
