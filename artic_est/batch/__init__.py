"""artic-est batch: many trials, in parallel, with one summary.

Modules:

    parallel.py   the workers: joblib's loky processes, or a dask.distributed cluster
    manifest.py   the trial list from a glob or a manifest (CSV / YAML, options per row)
    report.py     per-trial logs, one-page figures, the summary CSV
    plan.py       the plan and skip rule; run_batch
    trial.py      one trial's work (calibrate, track, write), in a worker
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .manifest import Trial, glob_trials, read_manifest
    from .plan import Options, run_batch

_LAZY = {  # public name -> the submodule that defines it
    "Trial": "manifest",
    "glob_trials": "manifest",
    "read_manifest": "manifest",
    "Options": "plan",
    "run_batch": "plan",
}

__all__ = [
    "Trial",
    "glob_trials",
    "read_manifest",
    "Options",
    "run_batch",
]


__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
