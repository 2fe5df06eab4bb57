"""The paper's simulation (Fig. 4): 480 Hz markers, 1 kHz prediction, 3 mm noise, 10 % and 50 % occlusion.

Per joint: RMSE [deg] and 2-sigma coverage of the filter (rows at 1 kHz) and of the RTS smoother,
over several seeds, after 0.5 s of convergence; the jerk model scaled to each recording by maximum
likelihood as `artic-est track` does (`--no-tune`: the plugin's jerk_psd as configured). `--plot fig.png` draws the error norm and the
covariance norm over time (Fig. 4's lower panels) for the first seed. Below the table, per occlusion: the
smoother's RMSE over the filter's at the same rows (the marker frames), per joint (median, worst), and the lowest
2σ coverage of each.

Run: python benchmarks/bench_tracking.py [--seeds 5] [--seconds 10] [--plugin index_finger | --config FILE.yaml]
     [--rate 480] [--no-tune] [--save out.json]
"""

from __future__ import annotations

import argparse

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.sources.sim import simulate
from artic_est.tracking.recording import track_recording, tracking_errors, tune_jerk_psd

from timing import save_json

SETTLE_S = 0.5


def scores(model, track, truth):
    """RMSE (nv,) [rad] and 2σ coverage (nv,) after SETTLE_S, and the per-row errors."""
    errors = tracking_errors(model, track, truth.time, truth.q)
    window = track.time > SETTLE_S
    rmse = np.sqrt(np.mean(errors[window] ** 2, axis=0))
    coverage = np.mean(np.abs(errors[window]) <= 2 * track.q_std[window], axis=0)
    return rmse, coverage, errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plugin", default="index_finger")
    parser.add_argument("--config", metavar="FILE.yaml", help="a body config instead of a plugin (e.g. plugins/hand/glove.yaml)")
    parser.add_argument("--rate", type=float, default=480.0, help="marker rate [Hz]")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--occlusions", type=float, nargs="+", default=[0.1, 0.5])
    parser.add_argument("--no-tune", action="store_true", help="keep the plugin's jerk_psd")
    parser.add_argument("--plot", metavar="FILE", help="error and covariance norm over time (first seed)")
    parser.add_argument("--save", metavar="FILE", help="write the figures as JSON")
    args = parser.parse_args()
    model = MarkerModel.from_yaml(args.config) if args.config else MarkerModel.from_plugin(args.plugin)
    results = {}
    curves = {}
    for occlusion in args.occlusions:
        rows = {"filter": [], "smoother": [], "filter at frames": []}
        for seed in range(args.seeds):
            data, truth = simulate(model, seconds=args.seconds, rate=args.rate, noise=0.003, occlusion=occlusion, seed=seed)
            tuned = model if args.no_tune else tune_jerk_psd(model, data)[0]
            filtered, _ = track_recording(tuned, data, output_hz=model.predict_hz)
            at_frames, smoothed = track_recording(tuned, data, smooth=True)
            for name, track in (("filter", filtered), ("smoother", smoothed), ("filter at frames", at_frames)):
                rmse, coverage, errors = scores(tuned, track, truth)
                rows[name].append((rmse, coverage))
                if seed == 0 and name == "filter":
                    curves[occlusion] = (track.time, np.linalg.norm(errors, axis=1), np.linalg.norm(track.q_std, axis=1))
        results[occlusion] = {
            name: {
                "rmse_deg": np.degrees(np.mean([r for r, _ in values], axis=0)).tolist(),
                "coverage": np.mean([c for _, c in values], axis=0).tolist(),
            }
            for name, values in rows.items()
        }
    names = model.tangent_names
    tuning = "jerk_psd as configured" if args.no_tune else "jerk_psd tuned per recording (maximum likelihood)"
    print(
        f"{args.config or args.plugin}: {args.seeds} seeds x {args.seconds:g} s, {args.rate:g} Hz markers, 3 mm noise, "
        f"filter rows at {model.predict_hz:g} Hz, {tuning}\n"
    )
    print("| occlusion | estimator | " + " | ".join(f"{n} RMSE deg (2σ cov.)" for n in names) + " |")
    print("|---|---|" + "---|" * len(names))
    for occlusion, by_name in results.items():
        for name, r in by_name.items():
            if name == "filter at frames":
                continue
            cells = " | ".join(f"{e:.2f} ({c:.2f})" for e, c in zip(r["rmse_deg"], r["coverage"]))
            print(f"| {occlusion:.0%} | {name} | {cells} |")
    print()
    joints = model.joint_table.v_index
    for occlusion, by_name in results.items():
        smoother, filter_ = by_name["smoother"], by_name["filter at frames"]
        ratio = (np.array(smoother["rmse_deg"]) / np.array(filter_["rmse_deg"]))[joints]
        cov_s, cov_f = np.array(smoother["coverage"])[joints], np.array(filter_["coverage"])[joints]
        worst, low_s, low_f = (model.joint_table.names[int(i)] for i in (np.argmax(ratio), np.argmin(cov_s), np.argmin(cov_f)))
        print(f"{occlusion:.0%} occlusion, smoother / filter RMSE at the marker frames, per joint: median {np.median(ratio):.2f}, "
              f"worst {ratio.max():.2f} ({worst}); lowest 2σ coverage: smoother {cov_s.min():.2f} ({low_s}), "
              f"filter {cov_f.min():.2f} ({low_f})")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        for occlusion, (time, error, std) in curves.items():
            axes[0].plot(time, np.degrees(error), lw=0.6, label=f"{occlusion:.0%} occlusion")
            axes[1].plot(time, np.degrees(std), lw=0.8, label=f"{occlusion:.0%} occlusion")
        axes[0].set_ylabel("|error| [deg]")
        axes[1].set_ylabel("|std of q| [deg]")
        axes[1].set_xlabel("time [s]")
        axes[0].legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"\nwrote {args.plot}")
    if args.save:
        save_json(args.save, {"results": {str(k): v for k, v in results.items()}})  # keyed by occlusion


if __name__ == "__main__":
    main()
