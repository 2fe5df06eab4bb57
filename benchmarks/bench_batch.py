"""`artic-est batch` wall time: in process (--jobs 1), loky (--jobs 2), a dask LocalCluster of 2 workers.

Simulates `--trials` recordings of `--seconds` at `--rate` (3 mm noise, 10 % occlusion) into a
temporary folder, then times the whole command as a user runs it (`python -m artic_est.cli batch
...`, process start, worker start-up and the summary included), `--repeats` times per case, and
checks that every case wrote the same angle files and summary numbers as the first. Beside the wall
time: the trials' own time (the summary's `seconds`, summed), the rest, wall - trials / workers
(process start, the parent's checks, worker and cluster start and stop, a core left idle at the
end), and the command's CPU time (user + system of it and of its worker processes [s]), which
other work on the machine slows much less than the wall: `jobs x` the first case's CPU over a
case's is the speed-up its workers would give on cores of their own. The 1-minute load average is
printed before the benchmark starts (other work on the machine) and after its last case (its own
processes count in that one). `--plots` adds batch --plots (a figure per trial). `--trees A B`
runs every case on each of these checkouts (PYTHONPATH, alternating within each repeat), to
compare two versions of the code in the same run.

Run: python benchmarks/bench_batch.py [--trials 8] [--seconds 10] [--rate 480] [--plugin index_finger]
     [--repeats 3] [--calibrate] [--plots] [--cases jobs1 loky2 dask2] [--trees DIR ...] [--save out.json]
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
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
    parser.add_argument("--trees", nargs="+", metavar="DIR", help="checkouts to run every case on, alternating (PYTHONPATH)")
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
        trees = {f"{os.path.basename(os.path.normpath(t))}:": os.path.abspath(t) for t in args.trees} if args.trees else {"": None}
        for tag, tree in trees.items():  # numba's cache, each checkout's
            env = {**os.environ, **({"PYTHONPATH": tree} if tree else {})}
            subprocess.run([*base, "--out-dir", str(folder / f"warm{tag.strip(':')}"), "--jobs", "1"], check=True, capture_output=True,
                           env=env)
        walls: dict[str, list[float]] = {}
        trials_s: dict[str, list[float]] = {}
        cpus: dict[str, list[float]] = {}
        reference = None
        for repeat in range(args.repeats):
            for (tag, tree), case in [(tree, case) for tree in trees.items() for case in args.cases]:
                out, name = folder / f"{tag.strip(':')}{case}_{repeat}", tag + case
                env = {**os.environ, **({"PYTHONPATH": tree} if tree else {})}
                used = resource.getrusage(resource.RUSAGE_CHILDREN)
                start = time.perf_counter()
                subprocess.run([*base, "--out-dir", str(out), *CASES[case]], check=True, capture_output=True, env=env)
                walls.setdefault(name, []).append(time.perf_counter() - start)
                now = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpus.setdefault(name, []).append(now.ru_utime + now.ru_stime - used.ru_utime - used.ru_stime)
                angles, rows, seconds = outputs(out)
                trials_s.setdefault(name, []).append(seconds)
                reference = (angles, rows) if reference is None else reference
                if (angles, rows) != reference:
                    raise SystemExit(f"{name}: its outputs differ from the first case's")
        load_after = os.getloadavg()[0]
    rows = []
    for name, w in walls.items():
        tag, case = name.rpartition(":")[::2]
        first = tag + (":" if tag else "") + args.cases[0]
        wall, work, cpu = float(np.median(w)), float(np.median(trials_s[name])), float(np.median(cpus[name]))
        speed_up = float(np.median(walls[first])) / wall
        cpu_speed_up = WORKERS[case] * float(np.median(cpus[first])) / cpu
        rows.append([name, wall, float(min(w)), speed_up, work, wall - work / WORKERS[case], cpu, cpu_speed_up])
    work = "calibrated and tracked" if args.calibrate else "tracked"
    print(f"{args.plugin}: {args.trials} trials x {args.seconds:g} s at {args.rate:g} Hz {work}{' and plotted' * args.plots}, "
          f"{args.repeats} repeats; identical outputs in every case; load average {load_before:.2f} before, {load_after:.2f} after "
          f"({os.cpu_count()} cores)\n")
    print(table(["case", "median wall s", "best wall s", f"speed-up vs {args.cases[0]}", "trials' s (sum)", "rest s", "CPU s",
                 f"jobs x CPU of {args.cases[0]} / CPU"], rows))
    if args.save:
        save_json(args.save, {"wall_s": walls, "trials_s": trials_s, "cpu_s": cpus, "load_average": [load_before, load_after]})


if __name__ == "__main__":
    main()
