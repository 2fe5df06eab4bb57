"""The whole hand (plugins/hand): filter speed, calibration speed, and the real Qualisys glove recording.

cycle      one 480 Hz marker frame = two 1 kHz `predict` + one `step` of the JerkEKF on the
           26-DOF hand (floating palm), on simulated frames (3 mm noise, 10 % occlusion) replayed
           in order: the dense 18-marker set (model.yaml) and a 30-marker set (the dense set plus
           a second marker on every finger's proximal and intermediate phalanx, on the thumb's
           metacarpal and proximal phalanx, and two more on the dorsum). Goal: <= 150 µs median.
calibrate  `calibrate(model, markers, frames=50)` of the dense hand from a simulated recording
           of a hand 25 % larger than the model, markers ~2 mm off. Goal: <= 5 s.
real       the real recording (../shared/data/real/qualisys_glove_grasp.tsv: 60 s, 100 Hz, mm,
           13 glove markers) with glove.yaml and glove_coupled.yaml: calibrated (`--frames`),
           tracked by the filter and the RTS smoother end to end (wall times), the per-marker RMS
           residual [mm], and the leave-one-marker-out error: each marker in turn hidden (NaN)
           while tracking, then the distance [mm] between its predicted position (the estimate's
           `model.positions(q)`) and its measured one, median and 95th percentile.

BLAS runs single-threaded here (OPENBLAS_NUM_THREADS=1 unless set): the filter and smoother
work on matrices of 26-78 rows, where OpenBLAS's threads only add overhead; on this 2-core
machine under load they made the smoother ~10x slower. `--blas-threads` changes it.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # must precede the first numpy import
    _threads = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--blas-threads=")), None)
    if _threads is None and "--blas-threads" in sys.argv:
        _threads = sys.argv[sys.argv.index("--blas-threads") + 1]
    os.environ.setdefault("OPENBLAS_NUM_THREADS", _threads or "1")

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.calibration.poses import seed_poses
from artic_est.config import MarkerConfig
from artic_est.sources import read_markers
from artic_est.sources.base import MarkerData
from artic_est.sources.sim import simulate
from artic_est.tracking.ekf import JerkEKF
from artic_est.tracking.recording import REFINE_SECONDS, refines_by_default, track_recording, tune_jerk_psd

from timing import Replay, Stats, command_line, measure, save_json, table

ROOT = Path(__file__).resolve().parent.parent
PLUGIN = ROOT / "plugins" / "hand"
REAL = ROOT.parent / "shared" / "data" / "real" / "qualisys_glove_grasp.tsv"
EXTRA_MARKERS = (  # 12 more markers for the 30-marker set: link, offset in that link [m]
    [(f"{f}_proximal_b", f"{f}_proximal", (0.75, -0.004, 0.008)) for f in ("index", "middle", "ring", "little")]
    + [(f"{f}_intermediate_b", f"{f}_intermediate", (0.8, 0.004, 0.007)) for f in ("index", "middle", "ring", "little")]
    + [("thumb_metacarpal_b", "thumb_metacarpal", (0.8, 0.004, 0.008)), ("thumb_proximal_b", "thumb_proximal", (0.8, -0.004, 0.007))]
)
EXTRA_DORSUM = (("mc2_base", (0.025, 0.015, 0.014)), ("mc4_head", (0.068, -0.016, 0.012)))


# scenes ----------------------------------------------------------------------------------------


def dense_hand() -> MarkerModel:
    """The plugin: 18 markers."""
    return MarkerModel.from_yaml(PLUGIN / "model.yaml")


def hand_30_markers() -> MarkerModel:
    """The plugin's hand with 30 markers (see the module docstring); the extra ones at a fraction of their bone's length."""
    base = dense_hand()
    cfg = base.config
    lengths = {cfg.urdf_info.joints[seg.joint].parent: seg.init for seg in cfg.segments}  # link -> its bone length [m]
    extra = [MarkerConfig(name, link, (fraction * lengths[link], y, z), 0.005) for name, link, (fraction, y, z) in EXTRA_MARKERS]
    extra += [MarkerConfig(name, "palm", xyz, 0.005) for name, xyz in EXTRA_DORSUM]
    markers = cfg.markers + tuple(extra)
    return MarkerModel(dataclasses.replace(cfg, markers=markers, marker_std=(cfg.marker_std[0],) * len(markers)))


# (a) the 480 Hz cycle --------------------------------------------------------------------------


def bench_cycle(calls: int, runs: int) -> dict[str, Stats]:
    out = {}
    for name, model in (("dense 18 markers", dense_hand()), ("30 markers", hand_30_markers())):
        data, _ = simulate(model, seconds=10.0, rate=480.0, noise=0.003, occlusion=0.1, seed=0)
        replay = Replay(JerkEKF(model), data.times, data.markers)
        out[f"cycle {name}"] = measure(replay.cycle, calls=calls, runs=runs)
    return out


# (b) calibration speed -------------------------------------------------------------------------


def bench_calibration(frames: int, repeats: int) -> dict:
    model = dense_hand()
    prm = model.params
    rng = np.random.default_rng(0)
    true = model.p.copy()
    true[prm.segments] *= 1.25
    true[prm.offsets] += rng.normal(0.0, 0.002, prm.offsets.stop - prm.offsets.start)
    data, _ = simulate(model, seconds=10.0, rate=100.0, noise=0.003, seed=0, params=true)
    times, last = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        last = calibrate(model, data.markers, frames=frames)
        times.append(time.perf_counter() - start)
    segment_error = (last.params - true)[prm.segments]
    return {
        "frames": frames,
        "seconds": times,
        "median_s": float(np.median(times)),
        "iterations": last.iterations,
        "segment_rms_error_mm": float(1000 * np.sqrt(np.mean(segment_error**2))),
        "segment_rms_error_initial_mm": float(1000 * np.sqrt(np.mean((model.p - true)[prm.segments] ** 2))),
        "marker_rms_mm_max": float(1000 * np.nanmax(last.rms_m)),
        "warnings": last.warnings,
    }


# (c) the real recording ------------------------------------------------------------------------


def marker_distances(model: MarkerModel, q: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """Distance (T, M) [m] between the model's markers at each q (T, nq) and the measured ones (NaN where missing)."""
    predicted = np.array([model.positions(qk) for qk in q])
    return np.linalg.norm(predicted - markers, axis=2)


def rms_mm(distances: np.ndarray) -> np.ndarray:
    return 1000 * np.sqrt(np.nanmean(distances**2, axis=0))


def smooth(model: MarkerModel, data: MarkerData):
    """(smoothed Track, None), or (None, the error) when the smoother fails on this recording."""
    try:
        return track_recording(model, data, smooth=True)[1], None
    except np.linalg.LinAlgError as error:
        return None, f"LinAlgError: {error}"


def bench_real(config: str, frames, loo_smooth: bool, consider: bool = True, keep_conventions: bool = True,
               refine: bool = False) -> dict:
    model0 = MarkerModel.from_yaml(PLUGIN / config)
    start = time.perf_counter()
    data = read_markers(REAL, names=model0.marker_names)
    read_s = time.perf_counter() - start
    start = time.perf_counter()
    # frames "all": the whole recording
    calib = calibrate(model0, data.markers, frames=frames, times=data.times, keep_conventions=keep_conventions)
    calib_s = time.perf_counter() - start
    start = time.perf_counter()
    model, jerk_scale = tune_jerk_psd(calib.model, data.head(20.0))  # as `artic-est track` does; keeps the couplings
    tune_s = time.perf_counter() - start
    start = time.perf_counter()
    if refine and refines_by_default(model):  # as `artic-est track` does after `--frames N`, on every marker (as calibrate)
        from artic_est.calibration.refine import refine_on_recording

        head = data.head(REFINE_SECONDS)
        model = refine_on_recording(model, head.times, head.markers)
    refine_s = time.perf_counter() - start
    start = time.perf_counter()
    filtered, _ = track_recording(model, data, consider=consider)
    filter_s = time.perf_counter() - start
    start = time.perf_counter()
    smoothed, smoother_error = smooth(model, data)
    smooth_s = time.perf_counter() - start
    names = model.marker_names
    result = {
        "config": config,
        "loo_smooth": loo_smooth,
        "consider": consider,
        "keep_conventions": keep_conventions,
        "frames": len(data),
        "calibration_frames": frames,
        "read_s": read_s,
        "calibrate_s": calib_s,
        "tune_s": tune_s,
        "refine_s": refine_s,
        "jerk_scale": jerk_scale,
        "filter_s": filter_s,
        "filter_us_per_frame": filtered.us_per_frame,
        "filter_and_smoother_s": smooth_s,
        "calibration_rms_mm": dict(zip(names, (1000 * calib.rms_m).tolist())),
        "calibration_warnings": calib.warnings,
        "unidentified": calib.unidentified,
        "segments_mm": {n: 1000 * float(v) for n, v in zip(model.params.names[model.params.segments], calib.params[model.params.segments])},
        "filter_rms_mm": dict(zip(names, rms_mm(marker_distances(model, filtered.q, data.markers)).tolist())),
        "smoother_rms_mm": dict(zip(names, rms_mm(marker_distances(model, smoothed.q, data.markers)).tolist())) if smoothed else None,
        "smoother_error": smoother_error,
        "gated": dict(zip(names, filtered.gated.sum(axis=0).tolist())),
    }
    loo = {}
    loo_start = time.perf_counter()
    for i, name in enumerate(names):
        hidden = data.markers.copy()
        hidden[:, i] = np.nan
        held_out = MarkerData(data.times, hidden, data.labels, data.rate)
        filt, _ = track_recording(model, held_out, consider=consider)
        smoothed_held_out = smooth(model, held_out)[0] if loo_smooth else None
        row = {}
        ik = seed_poses(model, hidden)  # per-frame IK on the same calibrated model, the other markers
        for label, qs in (("ik", ik), ("filter", filt.q), ("smoother", None if smoothed_held_out is None else smoothed_held_out.q)):
            if qs is None:
                continue
            predicted = np.array([model.positions(q)[i] for q in qs])
            d = 1000 * np.linalg.norm(predicted - data.markers[:, i], axis=1)
            d = d[~np.isnan(d)]
            row[label] = {"median_mm": float(np.median(d)), "p95_mm": float(np.percentile(d, 95))}
        loo[name] = row
    result["leave_one_out"] = loo
    result["leave_one_out_s"] = time.perf_counter() - loo_start
    return result


def print_real(r: dict) -> None:
    print(f"\n### {r['config']}: {r['frames']} frames, calibrated from {r['calibration_frames']}\n")
    print(
        table(
            ["step", "wall time s"],
            [["read TSV", r["read_s"]], ["calibrate", r["calibrate_s"]], ["tune jerk_psd", r["tune_s"]], ["refine", r["refine_s"]],
             ["filter", r["filter_s"]],
             ["filter + smoother", r["filter_and_smoother_s"]], ["leave-one-out (all markers)", r["leave_one_out_s"]]],
        )
    )
    print(f"\nfilter {r['filter_us_per_frame']:.0f} µs per frame")
    if r["smoother_error"]:
        print(f"smoother failed: {r['smoother_error']}")
    print()
    rows = []
    for name in r["filter_rms_mm"]:
        loo = r["leave_one_out"][name]
        smoother = r["smoother_rms_mm"][name] if r["smoother_rms_mm"] else "failed"
        row = [name, r["calibration_rms_mm"][name], r["filter_rms_mm"][name], smoother, r["gated"][name],
               loo["ik"]["median_mm"], loo["filter"]["median_mm"], loo["filter"]["p95_mm"]]
        if "smoother" in loo:
            row += [loo["smoother"]["median_mm"], loo["smoother"]["p95_mm"]]
        elif r["loo_smooth"]:
            row += ["failed", "failed"]
        rows.append(row)
    headers = [
        "marker", "calib RMS mm", "filter RMS mm", "smoother RMS mm", "gated",
        "LOO IK median mm", "LOO filter median mm", "LOO filter p95 mm",
    ]
    if r["loo_smooth"]:
        headers += ["LOO smoother median mm", "LOO smoother p95 mm"]
    print(table(headers, rows))
    print("\nsegments [mm]: " + ", ".join(f"{k} {v:.1f}" for k, v in r["segments_mm"].items()))
    for w in r["calibration_warnings"]:
        print(f"warning: {w}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=("cycle", "calibrate", "real"), action="append", help="run only these parts (repeatable)")
    parser.add_argument("--calls", type=int, default=2000, help="timed cycles per run (default 2000)")
    parser.add_argument("--runs", type=int, default=5, help="runs of --calls cycles (default 5)")
    parser.add_argument("--calib-repeats", type=int, default=3, help="calibrations timed (default 3)")
    parser.add_argument("--frames", type=lambda v: v if v == "all" else int(v), default=50,
                        help="calibration frames of the real recording, or all (the whole recording; default 50)")
    parser.add_argument("--loo-smooth", action="store_true", help="leave-one-out with the smoother too (slower)")
    parser.add_argument("--no-consider", action="store_true", help="track as if the calibrated model were exact (track --no-consider)")
    parser.add_argument("--refine", action="store_true",
                        help="refine a model calibrated from N frames on the recording first, as `artic-est track` does")
    parser.add_argument("--no-keep-conventions", action="store_true",
                        help="--frames N: keep the joint solve's moves along the directions left to the priors "
                        "(calibrate(keep_conventions=False))")
    parser.add_argument("--blas-threads", default=None, help="OPENBLAS_NUM_THREADS (default 1; read before numpy loads)")
    parser.add_argument("--save", metavar="FILE", help="write the results as JSON")
    args = parser.parse_args()
    parts = args.only or ["cycle", "calibrate", "real"]
    print(f"`{command_line()}`  (OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')})")
    out: dict = {"blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    if "cycle" in parts:
        stats = bench_cycle(args.calls, args.runs)
        print("\n### 480 Hz frame cycle (2 predictions + 1 update), 26-DOF hand\n")
        print(table(["case", "median µs", "p95 µs", "p99 µs", "spread µs", "n"],
                    [[k, s.median_us, s.p95_us, s.p99_us, s.spread_us, s.n] for k, s in stats.items()]))
        out["cycle"] = {k: dataclasses.asdict(s) for k, s in stats.items()}
    if "calibrate" in parts:
        c = bench_calibration(50, args.calib_repeats)
        print("\n### calibration of the dense hand from 50 frames (simulated, hand 25 % larger)\n")
        print(table(["median s", "runs s", "evaluations", "segment RMS error mm (initial)", "max marker RMS mm"],
                    [[c["median_s"], ", ".join(f"{t:.2f}" for t in c["seconds"]), c["iterations"],
                      f"{c['segment_rms_error_mm']:.2f} ({c['segment_rms_error_initial_mm']:.2f})", c["marker_rms_mm_max"]]]))
        for w in c["warnings"]:
            print(f"warning: {w}")
        out["calibrate"] = c
    if "real" in parts:
        out["real"] = []
        for config in ("glove.yaml", "glove_coupled.yaml"):
            r = bench_real(config, args.frames, args.loo_smooth, not args.no_consider, not args.no_keep_conventions, args.refine)
            print_real(r)
            out["real"].append(r)
    if args.save:
        save_json(args.save, out)


if __name__ == "__main__":
    main()
