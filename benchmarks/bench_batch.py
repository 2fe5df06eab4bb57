"""`artic-est batch` wall time: in process (--jobs 1), loky (--jobs 2), a dask LocalCluster of 2 workers.

Simulates `--trials` recordings of `--seconds` at `--rate` (3 mm noise, 10 % occlusion) into a
temporary folder, then times the whole command as a user runs it (`python -m artic_est.cli batch
...`, process start, worker start-up and the summary included), `--repeats` times per case, and
checks that every case wrote the same angle files and summary numbers as the first. Beside the wall
time: the trials' own time (the summary's `seconds`, summed: each worker's first trial includes its
imports and kernel loading), and the rest, wall - trials / workers (process start, the parent's
checks, cluster start and stop). The 1-minute load average is printed before the benchmark starts (other
work on the machine) and after its last case (its own processes count in that one). `--plots` adds batch --plots (a figure per trial).

Run: python benchmarks/bench_batch.py [--trials 8] [--seconds 10] [--rate 480] [--plugin index_finger]
     [--repeats 3] [--calibrate] [--plots] [--cases jobs1 loky2 dask2] [--save out.json]
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.sources.files import write_markers
from artic_est.sources.sim import simulate

from timing import save_json, table

CASES = {
    "jobs1": ["--jobs", "1"],
    "loky2": ["--jobs", "2"],
    "dask2": ["--backend", "dask", "--jobs", "2"],
}
WORKERS = {"jobs1": 1, "loky2": 2, "dask2": 2}


def outputs(folder: Path) -> tuple[dict[str, bytes], list[list[str]], float]:
    """The angle files' bytes, the summary without its seconds column, and the sum of that column [s]."""
    with open(folder / "summary.csv", newline="") as handle:
        table = list(csv.reader(handle))
    rows = [row[:3] + row[4:] for row in table]
    angles = {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv")) if p.name != "summary.csv"}
    return angles, rows, sum(float(row[3]) for row in table[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plugin", default="index_finger")
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=480.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--calibrate", action="store_true", help="calibrate each trial on itself first (batch --calibrate)")
    parser.add_argument("--plots", action="store_true", help="a figure per trial too (batch --plots)")
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--save", metavar="FILE", help="write the figures as JSON")
    args = parser.parse_args()
    load_before = os.getloadavg()[0]  # other work on the machine, before ours
    model = MarkerModel.from_plugin(args.plugin)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "data").mkdir()
        for seed in range(args.trials):
            data, _ = simulate(model, seconds=args.seconds, rate=args.rate, noise=0.003, occlusion=0.1, seed=seed)
            write_markers(folder / "data" / f"trial{seed}.c3d", data)
        base = [sys.executable, "-m", "artic_est.cli", "batch", "--plugin", args.plugin, "--markers", str(folder / "data" / "*.c3d")]
        base += ["--calibrate"] if args.calibrate else []
        base += ["--plots"] if args.plots else []
        subprocess.run([*base, "--out-dir", str(folder / "warm"), "--jobs", "1"], check=True, capture_output=True)  # numba's cache
        walls: dict[str, list[float]] = {}
        trials_s: dict[str, list[float]] = {}
        reference = None
        for repeat in range(args.repeats):
            for case in args.cases:
                out = folder / f"{case}_{repeat}"
                start = time.perf_counter()
                subprocess.run([*base, "--out-dir", str(out), *CASES[case]], check=True, capture_output=True)
                walls.setdefault(case, []).append(time.perf_counter() - start)
                angles, rows, seconds = outputs(out)
                trials_s.setdefault(case, []).append(seconds)
                reference = (angles, rows) if reference is None else reference
                if (angles, rows) != reference:
                    raise SystemExit(f"{case}: its outputs differ from the first case's")
        load_after = os.getloadavg()[0]
    first = float(np.median(walls[args.cases[0]]))
    rows = []
    for case, w in walls.items():
        wall, work = float(np.median(w)), float(np.median(trials_s[case]))
        rows.append([case, wall, float(min(w)), first / wall, work, wall - work / WORKERS[case]])
    work = "calibrated and tracked" if args.calibrate else "tracked"
    print(f"{args.plugin}: {args.trials} trials x {args.seconds:g} s at {args.rate:g} Hz {work}{' and plotted' * args.plots}, "
          f"{args.repeats} repeats; identical outputs in every case; load average {load_before:.2f} before, {load_after:.2f} after "
          f"({os.cpu_count()} cores)\n")
    print(table(["case", "median wall s", "best wall s", f"speed-up vs {args.cases[0]}", "trials' s (sum)", "rest s"], rows))
    if args.save:
        save_json(args.save, {"wall_s": walls, "trials_s": trials_s, "load_average": [load_before, load_after]})


if __name__ == "__main__":
    main()
