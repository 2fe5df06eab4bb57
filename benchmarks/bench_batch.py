"""`artic-est batch` wall time: in process (--jobs 1), loky (--jobs 2), a dask LocalCluster of 2 workers.

Simulates `--trials` recordings of `--seconds` at `--rate` (3 mm noise, 10 % occlusion) into a
temporary folder, then times the whole command as a user runs it (`python -m artic_est.cli batch
...`, process start, worker start-up and the summary included), `--repeats` times per case, and
checks that every case wrote the same angle files and summary numbers as the first.

Run: python benchmarks/bench_batch.py [--trials 8] [--seconds 10] [--rate 480] [--plugin index_finger]
     [--repeats 3] [--calibrate] [--cases jobs1 loky2 dask2] [--save out.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from artic_est.model import MarkerModel
from artic_est.sources.files import write_markers
from artic_est.sources.sim import simulate

from timing import command_line, environment, table

CASES = {
    "jobs1": ["--jobs", "1"],
    "loky2": ["--jobs", "2"],
    "dask2": ["--backend", "dask", "--jobs", "2"],
}


def outputs(folder: Path) -> tuple[dict[str, bytes], list[list[str]]]:
    """The angle files' bytes and the summary without its seconds column."""
    with open(folder / "summary.csv", newline="") as handle:
        rows = [row[:3] + row[4:] for row in csv.reader(handle)]
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv")) if p.name != "summary.csv"}, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plugin", default="index_finger")
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=480.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--calibrate", action="store_true", help="calibrate each trial on itself first (batch --calibrate)")
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--save", metavar="FILE", help="write the figures as JSON")
    args = parser.parse_args()
    model = MarkerModel.from_plugin(args.plugin)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "data").mkdir()
        for seed in range(args.trials):
            data, _ = simulate(model, seconds=args.seconds, rate=args.rate, noise=0.003, occlusion=0.1, seed=seed)
            write_markers(folder / "data" / f"trial{seed}.c3d", data)
        base = [sys.executable, "-m", "artic_est.cli", "batch", "--plugin", args.plugin, "--markers", str(folder / "data" / "*.c3d")]
        base += ["--calibrate"] if args.calibrate else []
        subprocess.run([*base, "--out-dir", str(folder / "warm"), "--jobs", "1"], check=True, capture_output=True)  # numba's cache
        walls: dict[str, list[float]] = {}
        reference = None
        for repeat in range(args.repeats):
            for case in args.cases:
                out = folder / f"{case}_{repeat}"
                start = time.perf_counter()
                subprocess.run([*base, "--out-dir", str(out), *CASES[case]], check=True, capture_output=True)
                walls.setdefault(case, []).append(time.perf_counter() - start)
                got = outputs(out)
                reference = got if reference is None else reference
                if got != reference:
                    raise SystemExit(f"{case}: its outputs differ from the first case's")
    first = float(np.median(walls[args.cases[0]]))
    rows = [[case, float(np.median(w)), float(min(w)), first / float(np.median(w))] for case, w in walls.items()]
    work = "calibrated and tracked" if args.calibrate else "tracked"
    print(f"{args.plugin}: {args.trials} trials x {args.seconds:g} s at {args.rate:g} Hz {work}, {args.repeats} repeats; "
          "identical outputs in every case\n")
    print(table(["case", "median wall s", "best wall s", f"speed-up vs {args.cases[0]}"], rows))
    if args.save:
        with open(args.save, "w") as handle:
            json.dump({"command": command_line(), "environment": environment(), "wall_s": walls}, handle, indent=2)
        print(f"saved {args.save}")


if __name__ == "__main__":
    main()
