"""Does calibration make tracking good? The filter with the calibrated model against the same filter given the true one.

Protocol, per body and seed:

* **Subject.** Segment lengths 10-20 % off the config (random sign), marker offsets ~3.5 mm off
  (Gaussian std), a fixed base ~5 mm / ~3 deg off (a floating base has no parameters).
* **Calibration recording** (range of motion): `--rom-seconds` s at 480 Hz, 3 mm noise (2 mm for
  the hands), 10 % occlusion. Calibrated from the config with N = `--frames` (20, 200, all).
* **Tracking recording**: another seed, `--seconds` s, in four conditions: nominal (10 %
  occlusion), occlusion50 (50 %), outliers (10 % occlusion, 1 % outliers thrown 2-4 cm, 0.5 label
  swaps per second), fast (10 % occlusion, speed 2). The motion depends on the seed only, so the
  conditions share it (fast runs it twice as fast).
* **Tracking** as `artic-est track` does on a file: the jerk model scaled by maximum likelihood on
  the recording's first 20 s (`tune_jerk_psd`), then `track_recording` (filter, rows at the
  marker frames). The reference is the true model (`model.with_params(truth)`), tuned and
  tracked the same way (never with `--refine`: it is the ideal, nothing to refine).
* **Scores**, per tangent coordinate after 0.5 s: RMSE pooled over the seeds; the **ratio**
  RMSE(calibrated) / RMSE(true model) (1 = calibration is as good as knowing the subject); the
  2σ coverage of the calibrated filter (fraction of rows with |error| <= 2 q_std; 0.95 = honest).

**Quick-start case**: the config IS the subject (no perturbation); calibrating it with 20 frames
and with the largest `--frames` entry must not make tracking worse than the config itself
(flagged when a joint's ratio exceeds NOT_WORSE).

Bodies: `finger` (the index finger plugin, 4 DOF, 7 markers), `hand` (the hand plugin, floating,
26 DOF, 18 markers), `thirdparty` (the Allegro right hand shipped by the PyPI package
`example-robot-data`, floating, 22 DOF, our 30 markers: see third_party.py), `trifinger` (TriFinger's robot finger from
the same package, fixed base, 3 DOF, our 8 markers; not in the defaults), or a config of yours (`--bodies FILE.yaml`,
2 mm noise).

The two library calls sit in `calibrate_model` and `track` below, one place each. As `artic-est track`
does, a model calibrated from N frames (the joint solve) is refined on the recording it tracks
(`track_recording(..., refine=True)`), a whole-recording calibration is not; `--refine` refines
every calibrated model, `--no-refine` none. `--frames all` is the whole-recording calibration
(`calibrate(..., frames="all", times=...)`, what `artic-est calibrate` does by default).

`--start-frames N` starts the whole-recording calibration from the joint solve on N frames instead of
`calibration.recording.RECORDING_START_FRAMES` (200): on the hand plugin (nominal) 800 brought the worst
joint from 4.49x to 1.62x the true model on seed 0 (2.28x, ring_dip, pooled over seeds 0-1), the
joint solve 5.8x longer (175 s against 30 s); over seeds 0-2 (pooled) only 2.86x -> 2.37x worst, median 1.23x -> 1.21x,
the whole calibration 1.14-1.22x longer.

Run: python benchmarks/bench_calibrated_tracking.py [--quick] [--bodies finger hand thirdparty trifinger FILE.yaml]
     [--frames 20 200 all] [--conditions ...] [--seconds 20] [--seeds 1] [--refine | --no-refine] [--start-frames N] [--save OUT.json]

BLAS threads are set to 1 (OPENBLAS_NUM_THREADS, unless already set).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from artic_est import MarkerData, simulate  # noqa: E402
from artic_est.body.model import MarkerModel  # noqa: E402
from artic_est.calibration import calibrate  # noqa: E402
from artic_est.calibration import recording as recording_calibration  # noqa: E402
from artic_est.calibration.subjects import perturbed_subject  # noqa: E402
from artic_est.cli import TUNE_SECONDS  # noqa: E402
from artic_est.tracking.recording import refines_by_default, track_recording, tracking_errors, tune_jerk_psd  # noqa: E402

from timing import save_json  # noqa: E402

# the two library calls: one place each -----------------------------------------------------------


def calibrate_model(model: MarkerModel, rom: MarkerData, frames) -> MarkerModel:  # frames: int or "all"
    """The model calibrated from the range-of-motion recording with `frames` frames (a count or "all")."""
    if frames == "all":  # the whole recording: the filter-likelihood fit (as `artic-est calibrate` does by default)
        return calibrate(model, rom.markers, frames="all", times=rom.times).model
    return calibrate(model, rom.markers, frames=frames).model


CONSIDER: bool | None = None  # None: as `track` on a file (the calibration's covariance carried); --no-consider: False


def track(model: MarkerModel, data: MarkerData, refine: bool | None):
    """Track a recording as `artic-est track` does: tune the jerk model (first 20 s), then filter (`refine`: refine first;
    None: as track, after a joint-solve calibration)."""
    tuned, _ = tune_jerk_psd(model, data.head(TUNE_SECONDS))
    refine = refines_by_default(tuned) if refine is None else refine
    filtered, _ = track_recording(tuned, data, refine=refine, consider=CONSIDER)
    return tuned, filtered


# the protocol ------------------------------------------------------------------------------------

RATE_HZ = 480.0
SETTLE_S = 0.5  # s of convergence left out of the scores
NOT_WORSE = 1.10  # quick-start: a joint's ratio above this is flagged
ROM_SETTINGS = {"occlusion": 0.1}
CONDITIONS = {
    "nominal": {"occlusion": 0.1},
    "occlusion50": {"occlusion": 0.5},
    "outliers": {"occlusion": 0.1, "outliers": 0.01, "swaps": 0.5},
    "fast": {"occlusion": 0.1, "speed": 2.0},
}
QUICK = {"bodies": ["finger"], "frames": ["20", "200"], "conditions": ["nominal", "outliers"]}
DEFAULTS = {"bodies": ["finger", "hand", "thirdparty"], "frames": ["20", "200", "all"], "conditions": list(CONDITIONS)}
NAMED_BODIES = ("finger", "hand", "thirdparty", "trifinger")


def is_config(name: str) -> bool:
    """Whether a `--bodies` entry is a config YAML's path (not a named body)."""
    return name.endswith((".yaml", ".yml"))


def load_body(name: str) -> tuple[MarkerModel, float, str]:
    """(model, marker noise std [m], description) of a body: a named one, or a config YAML's path (2 mm noise)."""
    if is_config(name):
        return MarkerModel.from_yaml(name), 0.002, f"{name} (a config of yours)"
    if name == "finger":
        return MarkerModel.from_plugin("index_finger"), 0.003, "index finger plugin"
    if name == "hand":
        return MarkerModel.from_plugin("hand"), 0.002, "hand plugin"
    import third_party

    if name == "trifinger":
        return third_party.trifinger(), 0.002, f"TriFinger's finger ({third_party.PACKAGE} {third_party.package_version()})"
    return third_party.allegro(), 0.002, f"Allegro right hand ({third_party.PACKAGE} {third_party.package_version()})"


class Score:
    """Squared errors and 2σ hits summed over the seeds, per tangent coordinate."""

    def __init__(self, nv: int) -> None:
        self.sq, self.hits, self.n = np.zeros(nv), np.zeros(nv), 0

    def add(self, model: MarkerModel, track_, truth) -> None:
        errors = tracking_errors(model, track_, truth.time, truth.q)
        window = track_.time > SETTLE_S
        self.sq += np.sum(errors[window] ** 2, axis=0)
        self.hits += np.sum(np.abs(errors[window]) <= 2 * track_.q_std[window], axis=0)
        self.n += int(np.count_nonzero(window))

    @property
    def mse(self) -> np.ndarray:
        return self.sq / self.n

    @property
    def rmse(self) -> np.ndarray:
        return np.sqrt(self.mse)

    @property
    def coverage(self) -> np.ndarray:
        return self.hits / self.n


def run_case(model, noise, truth_of, frames, conditions, args, quickstart: bool, log) -> dict:
    """One body, one case (perturbed subject or quick start): Scores per condition and model, calibration times."""
    nv = model.nv
    scores = {c: {label: Score(nv) for label in ["true"] + frames} for c in conditions}
    calib_s = {label: [] for label in frames}
    for seed in range(args.seeds):
        truth = truth_of(seed)
        true_model = model.with_params(truth)
        rom, _ = simulate(model, seconds=args.rom_seconds, rate=RATE_HZ, noise=noise, seed=1000 * seed + 1, params=truth, **ROM_SETTINGS)
        calibrated = {}
        for label in frames:
            t0 = time.perf_counter()
            calibrated[label] = calibrate_model(model, rom, "all" if label == "all" else int(label))
            calib_s[label].append(time.perf_counter() - t0)
            log(f"seed {seed}: calibrated with {label} frames in {calib_s[label][-1]:.1f} s")
        for condition in conditions:
            data, truth_rec = simulate(
                model, seconds=args.seconds, rate=RATE_HZ, noise=noise, seed=1000 * seed + 2, params=truth, **CONDITIONS[condition]
            )
            tuned, filtered = track(true_model, data, refine=False)
            scores[condition]["true"].add(tuned, filtered, truth_rec)
            for label in frames:
                tuned, filtered = track(calibrated[label], data, args.refine)
                scores[condition][label].add(tuned, filtered, truth_rec)
            log(f"seed {seed}: tracked {condition}")
    out = {}
    for condition, by_label in scores.items():
        ref = by_label["true"]
        out[condition] = {
            label: {
                "rmse": s.rmse.tolist(),
                "coverage": s.coverage.tolist(),
                "ratio": (s.rmse / ref.rmse).tolist(),
            }
            for label, s in by_label.items()
        }
        for label, s in by_label.items():  # pooled base ratios (xyz, rotation) for a floating base
            if model.floating:
                out[condition][label]["base_ratio"] = [
                    float(np.sqrt(s.mse[k].sum() / ref.mse[k].sum())) for k in (slice(0, 3), slice(3, 6))
                ]
    return {"conditions": out, "calibration_s": calib_s, "quickstart": quickstart}


# tables ------------------------------------------------------------------------------------------


def joint_slice(model: MarkerModel) -> slice:
    return slice(6, model.nv) if model.floating else slice(0, model.nv)


def summary_table(model: MarkerModel, case: dict) -> list[str]:
    """Per condition and model: joint RMSE, median / worst ratio, median / lowest coverage (and the base)."""
    names = model.tangent_names
    js = joint_slice(model)
    base_cols = " base xyz ratio | base rot ratio |" if model.floating else ""
    lines = [
        "| condition | model | joints RMSE deg | median ratio | worst ratio (joint) | median 2σ cov. | lowest cov. (joint) |" + base_cols,
        "|---|---|---:|---:|---|---:|---|" + ("---:|---:|" if model.floating else ""),
    ]
    for condition, by_label in case["conditions"].items():
        for label, r in by_label.items():
            rmse = np.degrees(np.sqrt(np.mean(np.square(np.array(r["rmse"])[js]))))
            ratio, cov = np.array(r["ratio"])[js], np.array(r["coverage"])[js]
            joints = names[js]
            worst, low = int(np.argmax(ratio)), int(np.argmin(cov))
            who = "true model" if label == "true" else f"calibrated, {label} frames"
            ratio_cells = "1 | –" if label == "true" else f"{np.median(ratio):.2f} | {ratio[worst]:.2f} ({joints[worst]})"
            base = ""
            if model.floating:
                base = " – | – |" if label == "true" else " {:.2f} | {:.2f} |".format(*r["base_ratio"])
            lines.append(
                f"| {condition} | {who} | {rmse:.2f} | {ratio_cells} | {np.median(cov):.2f} | {cov[low]:.2f} ({joints[low]}) |{base}"
            )
    return lines


def joint_table(model: MarkerModel, case: dict) -> list[str]:
    """Per condition and model, per tangent coordinate: ratio (coverage); the true model: RMSE deg (coverage)."""
    names = model.tangent_names
    lines = [
        "| condition | model | " + " | ".join(names) + " |",
        "|---|---|" + "---:|" * len(names),
    ]
    for condition, by_label in case["conditions"].items():
        for label, r in by_label.items():
            if label == "true":
                cells = [f"{np.degrees(e):.2f}° ({c:.2f})" for e, c in zip(r["rmse"], r["coverage"])]
                who = "true model: RMSE (cov.)"
            else:
                cells = [f"{q:.2f} ({c:.2f})" for q, c in zip(r["ratio"], r["coverage"])]
                who = f"{label} frames: ratio (cov.)"
            lines.append(f"| {condition} | {who} | " + " | ".join(cells) + " |")
    return lines


def quickstart_verdict(model: MarkerModel, case: dict) -> str:
    js = joint_slice(model)
    bad = []
    for condition, by_label in case["conditions"].items():
        for label, r in by_label.items():
            if label == "true":
                continue
            ratio = np.array(r["ratio"])[js]
            for k in np.flatnonzero(ratio > NOT_WORSE):
                bad.append((f"{condition}, {label} frames, {model.tangent_names[js][k]}", float(ratio[k])))
    cells = sum(len(by_label) - 1 for by_label in case["conditions"].values()) * len(model.tangent_names[js])
    if not bad:
        return f"quick start: calibrating never made a joint's RMSE worse than the config by more than {NOT_WORSE:g}x ({cells} cells)."
    worst = max(bad, key=lambda b: b[1])
    return (f"quick start: calibration made tracking WORSE than the config (ratio > {NOT_WORSE:g}) in {len(bad)} of {cells} "
            f"condition x frames x joint cells; worst {worst[0]} {worst[1]:.2f}")


# main --------------------------------------------------------------------------------------------


def parse_frames(values: list[str]) -> list[str]:
    out = []
    for v in values:
        if v != "all" and not (v.isdigit() and int(v) > 0):
            raise SystemExit(f"--frames: {v!r} is not a frame count or 'all'")
        out.append(v)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--bodies", nargs="+", metavar="BODY",
        help="finger, hand, thirdparty, trifinger, or a config's FILE.yaml (any body of yours; 2 mm noise) (default: the first "
        "three; --quick: finger)",
    )
    parser.add_argument("--frames", nargs="+", metavar="N|all", help="calibration frame counts (default 20 200 all; --quick: 20 200)")
    parser.add_argument(
        "--conditions", nargs="+", choices=tuple(CONDITIONS), help="tracking conditions (default: all four; --quick: nominal outliers)"
    )
    parser.add_argument("--seconds", type=float, default=20.0, help="tracking recording length in s (default 20)")
    parser.add_argument("--rom-seconds", type=float, default=20.0, help="calibration (range-of-motion) recording length in s (default 20)")
    parser.add_argument("--seeds", type=int, default=1, help="subjects (seeds) per body, scores pooled (default 1)")
    parser.add_argument(
        "--refine", action=argparse.BooleanOptionalAction, default=None,
        help="track the calibrated models with track_recording(refine=True) (track --refine); --no-refine: never "
        "(default: as `artic-est track`, when the model was calibrated from N frames by the joint solve)"
    )
    parser.add_argument("--no-consider", action="store_true", help="the filter takes the calibrated model as exact (track --no-consider)")
    parser.add_argument("--no-quickstart", action="store_true", help="skip the quick-start case (config = truth)")
    parser.add_argument(
        "--start-frames", type=int, metavar="N",
        help=f"--frames all: the joint solve that starts it on N frames (default {recording_calibration.RECORDING_START_FRAMES})",
    )
    parser.add_argument("--quick", action="store_true", help="a short run: finger, 20 and 200 frames, nominal and outliers (~1-2 min)")
    parser.add_argument("--save", metavar="OUT.json", help="write the results as JSON")
    args = parser.parse_args()
    if args.start_frames is not None:
        if args.start_frames <= 0:
            raise SystemExit(f"--start-frames: {args.start_frames} is not a positive frame count; give e.g. 800")
        recording_calibration.RECORDING_START_FRAMES = args.start_frames
    global CONSIDER
    CONSIDER = False if args.no_consider else None
    preset = QUICK if args.quick else DEFAULTS
    bodies = args.bodies or preset["bodies"]
    unknown = [b for b in bodies if b not in NAMED_BODIES and not is_config(b)]
    if unknown:
        raise SystemExit(f"--bodies: {unknown[0]!r} is none of {', '.join(NAMED_BODIES)}, nor a config's .yaml path")
    frames = parse_frames(args.frames or preset["frames"])
    conditions = args.conditions or preset["conditions"]
    start = time.perf_counter()

    def log(msg: str) -> None:
        print(f"[{time.perf_counter() - start:6.0f} s] {msg}", file=sys.stderr, flush=True)

    print(f"`python benchmarks/{os.path.basename(__file__)} {shlex.join(sys.argv[1:])}`\n")
    refine_note = {None: " Refined as track does (after a joint solve).", True: " --refine on.", False: " --no-refine."}[args.refine]
    refine_note += " --no-consider." if args.no_consider else ""
    refine_note += f" Whole-recording start: {recording_calibration.RECORDING_START_FRAMES} frames."
    print(f"{args.seeds} seed(s); calibration recording {args.rom_seconds:g} s, tracking recordings {args.seconds:g} s, "
          f"{RATE_HZ:g} Hz; scores after {SETTLE_S:g} s; jerk model tuned per recording (maximum likelihood, first "
          f"{TUNE_SECONDS:g} s).{refine_note}\n")

    results = {}
    for body in bodies:
        model, noise, description = load_body(body)
        log(f"{body}: {description}, nv {model.nv}, {model.n_markers} markers")
        calibrate(model, simulate(model, seconds=0.2, noise=noise, seed=99)[0].markers, frames=5)  # warm-up (numba)
        cases = {}
        rng_seed = {"finger": 0, "hand": 1, "thirdparty": 2}.get(body, 3)  # trifinger: 3, as a config
        cases["perturbed"] = run_case(
            model, noise,
            lambda s, model=model, seed=rng_seed: perturbed_subject(model, np.random.default_rng([seed, s]), 0.0035, told_only=True),
            frames, conditions, args, False, log,
        )
        if not args.no_quickstart:
            qs_frames = list(dict.fromkeys(["20", frames[-1]]))  # 20 and the largest count asked for
            cases["quickstart"] = run_case(model, noise, lambda s, model=model: model.p.copy(), qs_frames, conditions, args, True, log)
        results[body] = {"description": description, "noise_m": noise, "tangent_names": list(model.tangent_names), **cases}

        print(f"## {body}: {description} (nv {model.nv}, {model.n_markers} markers, {1000 * noise:g} mm noise)\n")
        for case_name, case in cases.items():
            times = ", ".join(f"{label} frames {np.median(t):.1f} s" for label, t in case["calibration_s"].items())
            if case_name == "perturbed":
                print("Subject off the config (lengths 10-20 %, offsets ~3.5 mm" + ("" if model.floating else ", base ~5 mm / 3°")
                      + "). Ratio = RMSE calibrated / RMSE true model (1 is ideal); "
                      "coverage of the calibrated filter's 2σ (0.95 is ideal). "
                      f"Calibration time: {times}.\n")
            else:
                print(f"Quick start: the config is the subject; ratio = RMSE calibrated / RMSE config. Calibration time: {times}.\n")
            print("\n".join(summary_table(model, case)) + "\n")
            if model.nv <= 8:
                print("\n".join(joint_table(model, case)) + "\n")
            if case_name == "quickstart":
                print(quickstart_verdict(model, case) + "\n")
    elapsed = time.perf_counter() - start
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}; total {elapsed:.0f} s")

    if args.save:
        save_json(
            args.save,
            {
                "settings": {
                    "seeds": args.seeds, "seconds": args.seconds, "rom_seconds": args.rom_seconds, "rate_hz": RATE_HZ,
                    "frames": frames, "conditions": {c: CONDITIONS[c] for c in conditions}, "rom": ROM_SETTINGS,
                    "refine": args.refine, "settle_s": SETTLE_S, "start_frames": recording_calibration.RECORDING_START_FRAMES,
                },
                "units": "rmse in the tangent space: rad (joints, base rotation), m (base position)",
                "results": results,
                "total_s": elapsed,
            },
        )


if __name__ == "__main__":
    main()
