"""Figures to files with matplotlib (Agg, no display): angles, errors, uncertainty, calibration.

* `plot_angles`: one panel per tracked joint, the estimate with its ±2σ band and the truth when
  known; then (with a truth) the absolute error per joint over time (the paper's Fig. 4), and the
  covariance norm sqrt(Σ σ_j²) over the joints with the markers used (Fig. 7). Angles in degrees,
  prismatic joints in mm. Input: an angles table (`read_angles` of an angles CSV / NPZ, or
  `io.angle_columns` of a Track).
* `plot_calibration`: the parameters of a calibrated YAML with their posterior stds as error bars
  (±1σ): base pose, segment lengths, marker offsets, and the per-marker RMS residual (Fig. 3).

Every figure is FIG_WIDTH_IN wide and ROW_HEIGHT_IN per panel row plus HEADER_IN, at DPI; the
functions return the (width, height) in pixels they wrote. Formats by extension: .png, .pdf, .svg.
The pieces (`new_figure`, `draw_angle`, `draw_markers_used`, `plot_units`, `save_figure`) also
draw `batch_report.plot_trial`'s page per trial.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .body.joints import ANGLE_DISPLAY, LENGTH_DISPLAY
from .body.model import MarkerModel
from .errors import ArticError
from .sources.base import atomic_output

Array = npt.NDArray[np.float64]

DPI = 100
FIG_WIDTH_IN = 10.0
ROW_HEIGHT_IN = 1.8
HEADER_IN = 0.6
FORMATS = (".png", ".pdf", ".svg")
NON_JOINT_COLUMNS = ("time", "nis", "markers_used")


@dataclass(frozen=True)
class AnglesTable:
    """An angles file (DESIGN.md "Results out") as columns.

    Attributes:
        time: (K,) [s].
        joints: Tracked joint names, in file order.
        values: (K, J) one column per joint, in the file's units.
        std: (K, J) their stds.
        markers_used: (K,) markers used per row (NaN when absent).
        degrees: True when angles are in degrees ('# units: deg').
    """

    time: Array
    joints: tuple[str, ...]
    values: Array
    std: Array
    markers_used: Array
    degrees: bool

    @classmethod
    def from_columns(cls, columns: Mapping[str, npt.ArrayLike], degrees: bool, source: str = "angles") -> AnglesTable:
        """From `io.angle_columns`-style columns: time, <joint>, <joint>_std, ..., nis, markers_used."""
        if "time" not in columns:
            raise ArticError(f"{source}: no 'time' column; an angles file starts with time")
        joints = tuple(
            name for name in columns if name not in NON_JOINT_COLUMNS and not name.startswith("base_")
            and not name.endswith("_std") and f"{name}_std" in columns
        )
        if not joints:
            raise ArticError(f"{source}: no '<joint>, <joint>_std' column pair; is this an angles file from artic-est track?")
        time = np.asarray(columns["time"], dtype=float)
        values = np.column_stack([np.asarray(columns[j], dtype=float) for j in joints])
        std = np.column_stack([np.asarray(columns[f"{j}_std"], dtype=float) for j in joints])
        used = np.asarray(columns.get("markers_used", np.full(len(time), np.nan)), dtype=float)
        return cls(time, joints, values, std, used, degrees)


def read_angles(path: str | os.PathLike) -> AnglesTable:
    """Read an angles CSV (a first line '# units: deg' when in degrees) or NPZ written by `track`."""
    source = os.fspath(path)
    ext = os.path.splitext(source)[1].lower()
    try:
        if ext == ".npz":
            with np.load(source, allow_pickle=False) as npz:
                columns = {key: npz[key] for key in npz.files if npz[key].ndim == 1 and npz[key].dtype.kind in "fiu"}
                degrees = "units" in npz.files and str(npz["units"]) == "deg"
            return AnglesTable.from_columns(columns, degrees, source)
        if ext != ".csv":
            raise ArticError(f"{source}: unknown angles format '{ext}'; give the .csv or .npz that track wrote")
        with open(source, newline="") as handle:
            lines = handle.read().splitlines()
    except OSError as error:
        raise ArticError(f"{source}: cannot read ({error.strerror or error})") from None
    degrees = bool(lines) and lines[0].replace(" ", "").lower() == "#units:deg"
    rows = [row for row in csv.reader(line for line in lines if not line.startswith("#")) if row]
    if len(rows) < 2:
        raise ArticError(f"{source}: no data rows; the angles file is empty")
    header, body = rows[0], rows[1:]
    try:
        table = np.array(body, dtype=float)
    except ValueError:
        raise ArticError(f"{source}: a cell is not a number; is this an angles file from artic-est track?") from None
    if table.ndim != 2 or table.shape[1] != len(header):
        raise ArticError(f"{source}: rows do not all have the header's {len(header)} columns")
    return AnglesTable.from_columns(dict(zip(header, table.T)), degrees, source)


def plot_units(table: AnglesTable, model: MarkerModel | None) -> tuple[Array, list[str]]:
    """Per joint: factor from file units to plot units (J,), and the unit's name (deg, or mm for a prismatic joint)."""
    factors: list[float] = []
    units: list[str] = []
    for name in table.joints:
        prismatic = model is not None and name in model.config.urdf_info.joints and model.config.urdf_info.joints[name].type == "prismatic"
        if prismatic:
            factor, unit = LENGTH_DISPLAY
        elif table.degrees:
            factor, unit = 1.0, ANGLE_DISPLAY[1]
        else:
            factor, unit = ANGLE_DISPLAY[0], ANGLE_DISPLAY[1] if model is not None else "deg (rad × 180/π)"
        factors.append(factor)
        units.append(unit)
    return np.array(factors), units


def truth_joint_values(model: MarkerModel, truth, times: Array) -> Array:
    """The truth's joint values (K, J) [rad or m] at the nearest truth sample to each time (K,) [s]."""
    index = np.clip(np.searchsorted(truth.time, times - 1e-9), 0, len(truth.time) - 1)
    return np.array([model.joint_values(truth.q[i]) for i in index]).reshape(len(times), -1)


def new_figure(rows: int):
    """A matplotlib Figure (no pyplot, no display) FIG_WIDTH_IN wide, HEADER_IN + ROW_HEIGHT_IN per row high."""
    from matplotlib.figure import Figure

    height = HEADER_IN + ROW_HEIGHT_IN * rows
    return Figure(figsize=(FIG_WIDTH_IN, height), dpi=DPI)


def check_figure_path(path: str | os.PathLike) -> None:
    """ArticError unless path ends in a figure format (.png, .pdf, .svg) in an existing folder."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in FORMATS:
        raise ArticError(f"{path}: unknown figure format '{ext}'; write one of {', '.join(FORMATS)}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ArticError(f"{path}: folder {folder} does not exist; create it first")


def save_figure(figure, path: str | os.PathLike) -> tuple[int, int]:
    """Write the figure atomically at DPI (format by extension); returns its (width, height) in pixels."""
    check_figure_path(path)
    with atomic_output(path) as tmp:
        figure.savefig(tmp, dpi=DPI)
    width, height = figure.get_size_inches() * DPI
    return int(round(width)), int(round(height))


def draw_angle(ax, t: Array, value: Array, std: Array, label: str, reference: Array | None = None) -> None:
    """One joint on `ax`: the estimate over time t (K,) [s] with its ±2σ band, and the truth (dashed) when given, in plot units."""
    ax.fill_between(t, value - 2 * std, value + 2 * std, color="C0", alpha=0.25, linewidth=0, label="±2σ")
    ax.plot(t, value, color="C0", linewidth=1.0, label="estimate")
    if reference is not None:
        ax.plot(t, reference, color="k", linewidth=0.8, linestyle="--", label="truth")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def draw_markers_used(ax, t: Array, used: Array) -> None:
    """The markers used at each time t (K,) [s], as steps, on `ax` (a twin axis in `plot_angles`)."""
    ax.step(t, used, where="post", color="0.5", linewidth=0.6)
    ax.set_ylabel("markers used", color="0.4")


def plot_angles(
    path: str | os.PathLike,
    table: AnglesTable,
    model: MarkerModel | None = None,
    truth=None,
    title: str = "",
) -> tuple[int, int]:
    """Joint angles with ±2σ bands (and the truth), the error (with a truth) and the covariance norm.

    Args:
        path: Output figure (.png, .pdf, .svg).
        table: The estimates.
        model: The tracked model: units per joint, and needed to read a truth.
        truth: A `sources.sim.Truth` of the recording (its joints must be the model's).
        title: Figure title.

    Returns:
        (width, height) of the figure in pixels.
    """
    if truth is not None and model is None:
        raise ArticError("truth: give `model` too, to map the truth's configurations to joints")
    factor, units = plot_units(table, model)
    values, std = table.values * factor, table.std * factor
    reference = None
    if truth is not None and model is not None:  # a truth without a model is refused above
        if tuple(truth.joints) != tuple(model.joint_names) or tuple(model.joint_names) != table.joints:
            raise ArticError(
                f"truth: its joints {list(truth.joints)} are not the model's {list(model.joint_names)} "
                f"and the file's {list(table.joints)}; give the truth of this recording"
            )
        raw = truth_joint_values(model, truth, table.time)
        reference = raw * model.joint_table.display_scale  # the truth's joints are the table's (checked above)
    n = len(table.joints)
    rows = n + 1 + (truth is not None)
    figure = new_figure(rows)
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    t = table.time
    for k, name in enumerate(table.joints):
        draw_angle(axes[k], t, values[:, k], std[:, k], f"{name}\n[{units[k]}]", None if reference is None else reference[:, k])
    axes[0].legend(loc="upper right", fontsize="small", ncol=3)
    row = n
    if reference is not None:
        ax = axes[row]
        for k, name in enumerate(table.joints):
            ax.plot(t, np.abs(values[:, k] - reference[:, k]), linewidth=0.8, label=name)
        ax.set_ylabel("|error|\n[" + ", ".join(sorted(set(units))) + "]")
        ax.legend(loc="upper right", fontsize="small", ncol=min(n, 6))
        ax.grid(alpha=0.3)
        row += 1
    ax = axes[row]
    ax.plot(t, np.sqrt(np.sum(std**2, axis=1)), color="C3", linewidth=1.0, label="√Σσ²")
    ax.set_ylabel("cov. norm\n[" + ", ".join(sorted(set(units))) + "]")
    ax.grid(alpha=0.3)
    if np.isfinite(table.markers_used).any():
        draw_markers_used(ax.twinx(), t, table.markers_used)
    axes[-1].set_xlabel("time [s]")
    figure.suptitle(title or "joint estimates")
    figure.tight_layout(rect=(0, 0, 1, 1))
    return save_figure(figure, path)


def plot_calibration(path: str | os.PathLike, calibrated_yaml: str | os.PathLike, title: str = "") -> tuple[int, int]:
    """Bars of a calibrated YAML's parameters with ±1σ error bars (its stds are the posterior stds).

    Panels: base position [mm] and orientation (roll, pitch, yaw) [deg] for a fixed base, segment
    lengths [mm], marker offsets x, y, z [mm] per marker, and the `calibration:` block's per-marker
    RMS residual [mm] when present. Returns (width, height) in pixels.
    """
    model = MarkerModel.from_yaml(Path(calibrated_yaml))
    config, prm = model.config, model.params
    panels: list[tuple[str, list[str], Array, Array]] = []
    if not model.floating:
        prior = config.base.prior
        panels.append(("base position [mm]", ["x", "y", "z"], 1000 * np.array(prior.xyz), 1000 * np.array(prior.std_xyz)))
        panels.append(("base orientation [deg]", ["roll", "pitch", "yaw"], np.degrees(prior.rpy), np.degrees(prior.std_rot)))
    if config.segments:
        seg = prm.segments
        lengths = [n.removesuffix(".length") for n in prm.names[seg]]
        panels.append(("segment lengths [mm]", lengths, 1000 * prm.values[seg], 1000 * prm.std[seg]))
    rms = (config.calibration or {}).get("rms_m")
    rows = len(panels) // 2 + len(panels) % 2 + 1 + (rms is not None)
    figure = new_figure(rows)
    grid = figure.add_gridspec(rows, 2)
    for i, (label, names, value, err) in enumerate(panels):
        ax = figure.add_subplot(grid[i // 2, i % 2])
        ax.bar(names, value, yerr=err, capsize=4, color="C0", alpha=0.8)
        ax.set_ylabel(label, fontsize="small")
        ax.grid(axis="y", alpha=0.3)
    row = len(panels) // 2 + len(panels) % 2
    ax = figure.add_subplot(grid[row, :])
    offsets = 1000 * prm.values[prm.offsets].reshape(-1, 3)
    offset_std = 1000 * prm.std[prm.offsets].reshape(-1, 3)
    x = np.arange(model.n_markers)
    for axis in range(3):
        ax.bar(x + (axis - 1) * 0.27, offsets[:, axis], width=0.27, yerr=offset_std[:, axis], capsize=2, label="xyz"[axis])
    ax.set_xticks(x, model.marker_names)
    ax.set_ylabel("marker offsets [mm]", fontsize="small")
    ax.legend(fontsize="small", ncol=3)
    ax.grid(axis="y", alpha=0.3)
    if rms is not None:
        ax = figure.add_subplot(grid[row + 1, :])
        if isinstance(rms, dict):
            names, values = list(rms), [float(v) for v in rms.values()]
        else:
            names, values = list(model.marker_names), [float(v) for v in np.ravel(rms)]
        ax.bar(names, 1000 * np.array(values), color="C2", alpha=0.8)
        ax.set_ylabel("RMS residual [mm]", fontsize="small")
        ax.grid(axis="y", alpha=0.3)
    figure.suptitle(title or f"calibration of {config.name} (±1σ)")
    figure.tight_layout()
    return save_figure(figure, path)


__all__ = [
    "AnglesTable", "check_figure_path", "draw_angle", "draw_markers_used", "new_figure", "plot_angles", "plot_calibration", "plot_units",
    "read_angles", "save_figure", "truth_joint_values",
]
