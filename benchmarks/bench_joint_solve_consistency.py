"""Is the joint solve's posterior honest where it matters for the angles? Its error against the covariance it carries.

Per subject (the index finger, lengths 10-20 % off the config, offsets ~3.5 mm, as
bench_calibrated_tracking.py; `--quick-start`: the config is the subject): an 8 s range-of-motion
recording at 480 Hz (3 mm noise, 10 % occlusion), calibrated from N frames (`calibrate(frames=N)`).
The parameter error e = p_hat - p_true is mapped into each joint at the recording's poses
(linearly, at the truth: dq = -J_q^+ J_p e) and divided by the std the calibrated model's
covariance gives that joint there (the consider filter's term); per joint, the RMS of that ratio over
poses and subjects (1 = honest). Beside it, the mean Mahalanobis² of e under the joint solve's
posterior covariance (its expectation: the free parameters' count). A ratio that grows with N is
a bias that does not shrink with the posterior (errors in variables).

Run: python benchmarks/bench_joint_solve_consistency.py [--frames 10 20 60] [--subjects 30] [--quick-start]

BLAS threads are set to 1 (OPENBLAS_NUM_THREADS, unless already set).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads BLAS

import argparse  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from artic_est import simulate  # noqa: E402
from artic_est.body.model import MarkerModel  # noqa: E402
from artic_est.calibration import calibrate  # noqa: E402
from artic_est.calibration.subjects import perturbed_subject  # noqa: E402


def angle_ratios(model: MarkerModel, truth: np.ndarray, p_hat: np.ndarray, covariance: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """(n, nv): the linear angle error of p_hat - truth at poses qs over the std `covariance` (P, P) gives it there."""
    _, jq, jp = model.with_params(truth).batch_kinematics(qs)
    n = len(qs)
    sensitivity = np.linalg.pinv(jq.reshape(n, -1, model.nv)) @ jp.reshape(n, -1, len(model.p))  # (n, nv, P)
    error = -sensitivity @ (p_hat - truth)
    std = np.sqrt(np.einsum("nvp,pq,nvq->nv", sensitivity, covariance, sensitivity))
    return error / std


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, nargs="+", default=[10, 20, 60], help="calibration frame counts (default 10 20 60)")
    parser.add_argument("--subjects", type=int, default=30, help="subjects (seeds) per frame count (default 30)")
    parser.add_argument("--quick-start", action="store_true", help="the config is the subject")
    args = parser.parse_args()
    model = MarkerModel.from_plugin("index_finger")
    free = model.params.std > 0
    print(f"`python benchmarks/{os.path.basename(__file__)} {shlex.join(sys.argv[1:])}`\n")
    print("| frames | subjects | " + " | ".join(model.tangent_names) + " | Mahalanobis² (expected) |")
    print("|---:|---:|" + "---:|" * model.nv + "---:|")
    for frames in args.frames:
        squares, counts, distances = np.zeros(model.nv), 0, []
        for seed in range(args.subjects):
            rng = np.random.default_rng([0, seed])
            truth = model.p.copy() if args.quick_start else perturbed_subject(model, rng, 0.0035, told_only=True)
            rom, run = simulate(model, seconds=8.0, rate=480.0, noise=0.003, seed=1000 * seed + 1, params=truth, occlusion=0.1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = calibrate(model, rom.markers, frames=frames)
            z = angle_ratios(model, truth, result.params, result.model.param_covariance, run.q[::40])
            squares += np.sum(z**2, axis=0)
            counts += len(z)
            e = (result.params - truth)[free]
            distances.append(float(e @ np.linalg.solve(result.covariance[np.ix_(free, free)], e)))
        cells = " | ".join(f"{v:.2f}" for v in np.sqrt(squares / counts))
        print(f"| {frames} | {args.subjects} | {cells} | {np.mean(distances):.1f} ({int(free.sum())}) |")


if __name__ == "__main__":
    main()
