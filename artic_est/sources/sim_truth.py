"""What a simulated recording really was (`Truth`), and its NPZ file beside the markers (`write_truth`, `read_truth`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from .base import atomic_output

Array = npt.NDArray[np.float64]

TRUTH_KEYS = ("time", "q", "qd", "joints", "params", "param_names", "markers_clean")
"""Keys every truth file holds (DESIGN.md); `write_truth` adds the rest of `Truth`."""


@dataclass(frozen=True)
class Truth:
    """What a simulated recording really was.

    Attributes:
        time: Timestamps of shape (T,) in [s].
        q: Configurations of shape (T, nq) (see `artic_est.body.model` for the layout).
        qd: Tangent velocities of shape (T, nv): d/dt of pin.difference(q(t), q(t + dt)) / dt.
        qdd: Tangent accelerations of shape (T, nv), the time derivative of `qd`.
        joints: The tracked joint names (the floating base, if any, is q[0:7] and not listed).
        params: The true parameter vector of shape (P,) (model units: [m], [rad]).
        param_names: The P parameter names.
        markers_clean: Noise-free marker positions of shape (T, M, 3) in [m], by marker (never swapped).
        labels: The M marker names.
        occluded: Hidden samples of shape (T, M), by label (NaN in the markers).
        outliers: Samples thrown 2-4 cm, of shape (T, M), by label.
        swapped: Samples whose label carries another marker's position, of shape (T, M).
        swaps: Swap events of shape (S, 4): first frame, end frame (exclusive), the two marker indices.
        bursts: Burst events of shape (B, 2): first frame, end frame (exclusive).
        burst_markers: The markers each burst hides, of shape (B, M).
        settings: The arguments `simulate` was called with.
    """

    time: Array
    q: Array
    qd: Array
    qdd: Array
    joints: tuple[str, ...]
    params: Array
    param_names: tuple[str, ...]
    markers_clean: Array
    labels: tuple[str, ...] = ()
    occluded: npt.NDArray[np.bool_] | None = None
    outliers: npt.NDArray[np.bool_] | None = None
    swapped: npt.NDArray[np.bool_] | None = None
    swaps: npt.NDArray[np.int64] | None = None
    bursts: npt.NDArray[np.int64] | None = None
    burst_markers: npt.NDArray[np.bool_] | None = None
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_frames, n_markers = self.markers_clean.shape[:2]
        defaults = {
            "occluded": np.zeros((n_frames, n_markers), bool),
            "outliers": np.zeros((n_frames, n_markers), bool),
            "swapped": np.zeros((n_frames, n_markers), bool),
            "swaps": np.zeros((0, 4), np.int64),
            "bursts": np.zeros((0, 2), np.int64),
            "burst_markers": np.zeros((0, n_markers), bool),
        }
        for name, default in defaults.items():
            value = getattr(self, name)
            if value is not None:
                default = np.asarray(value, dtype=default.dtype).reshape(-1, *default.shape[1:])
            object.__setattr__(self, name, default)
        for name in ("joints", "param_names", "labels"):
            object.__setattr__(self, name, tuple(str(x) for x in getattr(self, name)))

    @property
    def n_outliers(self) -> int:
        """Number of outlier samples injected."""
        assert self.outliers is not None  # __post_init__ sets every mask and event array
        return int(self.outliers.sum())

    @property
    def n_swaps(self) -> int:
        """Number of label-swap events injected."""
        assert self.swaps is not None
        return len(self.swaps)

    @property
    def n_bursts(self) -> int:
        """Number of occlusion bursts injected."""
        assert self.bursts is not None
        return len(self.bursts)

    @property
    def occlusion_ratio(self) -> float:
        """Fraction of marker samples hidden, i.i.d. and bursts together."""
        assert self.occluded is not None
        return float(self.occluded.mean()) if self.occluded.size else 0.0


def truth_path(markers_path: str | os.PathLike[str]) -> str:
    """The truth file beside a markers file: `trial.c3d` -> `trial.truth.npz`."""
    return os.path.splitext(os.fspath(markers_path))[0] + ".truth.npz"


def write_truth(path: str | os.PathLike[str], truth: Truth) -> None:
    """Write a truth NPZ: DESIGN.md's keys (`TRUTH_KEYS`) plus qdd, labels, the injection masks and events, settings (JSON)."""
    arrays: dict[str, Any] = {  # Any: np.savez's typed allow_pickle keyword would otherwise take the **arrays
        "time": truth.time,
        "q": truth.q,
        "qd": truth.qd,
        "qdd": truth.qdd,
        "joints": np.array(truth.joints, dtype=str),
        "params": truth.params,
        "param_names": np.array(truth.param_names, dtype=str),
        "markers_clean": truth.markers_clean,
        "labels": np.array(truth.labels, dtype=str),
        "occluded": truth.occluded,
        "outliers": truth.outliers,
        "swapped": truth.swapped,
        "swaps": truth.swaps,
        "bursts": truth.bursts,
        "burst_markers": truth.burst_markers,
        "settings": np.array(json.dumps(truth.settings)),
    }
    with atomic_output(os.fspath(path)) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def read_truth(path: str | os.PathLike[str]) -> Truth:
    """Read a truth NPZ written by `write_truth` (or any NPZ with DESIGN.md's keys)."""
    source = os.fspath(path)
    try:
        with np.load(source, allow_pickle=False) as npz:
            content = {key: npz[key] for key in npz.files}
    except (OSError, ValueError) as error:
        raise MarkerDataError(f"{source}: cannot read a truth NPZ ({error})") from None
    missing = [key for key in TRUTH_KEYS if key not in content]
    if missing:
        raise MarkerDataError(f"{source}: truth file lacks {missing}; it needs the keys {list(TRUTH_KEYS)}")
    qd = np.asarray(content["qd"], dtype=float)
    settings = json.loads(str(content["settings"])) if "settings" in content else {}
    return Truth(
        time=np.asarray(content["time"], dtype=float),
        q=np.asarray(content["q"], dtype=float),
        qd=qd,
        qdd=np.asarray(content["qdd"], dtype=float) if "qdd" in content else np.full_like(qd, np.nan),
        joints=tuple(content["joints"].tolist()),
        params=np.asarray(content["params"], dtype=float),
        param_names=tuple(content["param_names"].tolist()),
        markers_clean=np.asarray(content["markers_clean"], dtype=float),
        labels=tuple(content["labels"].tolist()) if "labels" in content else (),
        settings=settings,
        **{key: content.get(key) for key in ("occluded", "outliers", "swapped", "swaps", "bursts", "burst_markers")},
    )
