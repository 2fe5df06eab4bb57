"""Results out (DESIGN.md "Results out").

Angles CSV / NPZ of a Track (`write_angles`): time, per tracked joint `<joint>` and `<joint>_std`,
the floating base's pose and stds, `nis`, `markers_used` (OpenSim's .mot / .sto: `opensim_files`; a
C3D of results with the recording: `marker_results`). Calibrated YAML
(`write_calibrated_yaml`): the input config schema, `urdf:` relative to the new file, every
calibrated value as the initial value, every std the posterior std, and a `calibration:` block;
`MarkerModel.from_yaml` (`--config`) loads it like any model. Every file is written to a temporary
name and moved into place: a failure leaves no partial file.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from ..body.model import MarkerModel
from ..config import ModelConfig, parse_config
from ..errors import ArticError, TrackingError
from ..sources.base import MarkerData, atomic_output
from ..tracking.recording import Track

if TYPE_CHECKING:  # the core never imports this module; only its type is named here
    from ..calibration import CalibrationResult

# angles CSV / NPZ ---------------------------------------------------------------------------------

BASE_POSE_COLUMNS = ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")
BASE_STD_COLUMNS = ("base_x_std", "base_y_std", "base_z_std", "base_rx_std", "base_ry_std", "base_rz_std")


def angle_columns(model: MarkerModel, track: Track, degrees: bool = False) -> dict[str, np.ndarray]:
    """The CSV's columns in order: time, <joint>, <joint>_std per joint, the base, nis, markers_used.

    Angles in [rad] (or [deg] with degrees), prismatic joints and base position in [m].
    """
    columns: dict[str, np.ndarray] = {"time": track.time}
    table = model.joint_table
    values = np.array([model.joint_values(q) for q in track.q]).reshape(len(track), -1)
    for n, name in enumerate(table.names):
        scale = np.degrees(1.0) if (degrees and not table.prismatic[n]) else 1.0
        columns[name] = values[:, n] * scale
        columns[f"{name}_std"] = track.q_std[:, table.v_index[n]] * scale
    if model.floating:
        for i, name in enumerate(BASE_POSE_COLUMNS):
            columns[name] = track.q[:, i]
        for i, name in enumerate(BASE_STD_COLUMNS):
            columns[name] = track.q_std[:, i] * (np.degrees(1.0) if degrees and i >= 3 else 1.0)
    columns["nis"] = track.nis
    columns["markers_used"] = track.used.sum(axis=1)
    return columns


def write_angles_csv(path: str | os.PathLike, model: MarkerModel, track: Track, degrees: bool = False) -> None:
    """Angles CSV, one row per track row; a first line '# units: deg' when in degrees. Atomic."""
    columns = angle_columns(model, track, degrees)
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as handle:
        if degrees:
            handle.write("# units: deg\n")
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in zip(*columns.values()):
            writer.writerow([int(v) if isinstance(v, (np.integer,)) else f"{v:.9g}" for v in row])


def write_angles_npz(path: str | os.PathLike, model: MarkerModel, track: Track, degrees: bool = False) -> None:
    """The CSV's columns plus q, qd, qdd, q_std, the q covariance q_cov (K, nv, nv), used/gated masks and the names, as NPZ."""
    columns: dict[str, Any] = angle_columns(model, track, degrees)  # Any: np.savez's typed allow_pickle keyword would take **columns
    with atomic_output(path) as tmp:
        np.savez(
            tmp,
            **columns,
            q=track.q,
            qd=track.qd,
            qdd=track.qdd,
            q_std=track.q_std,
            q_cov=track.q_cov,
            dof=track.dof,
            used=track.used,
            gated=track.gated,
            joints=np.array(model.joint_names),
            tangent_names=np.array(model.tangent_names),
            markers=np.array(model.marker_names),
            units=np.array("deg" if degrees else "rad"),
        )


ANGLE_FORMATS = (".csv", ".npz", ".mot", ".sto", ".c3d")


def check_angles_path(path: str | os.PathLike) -> None:
    """ArticError unless `path` is an angles file (`ANGLE_FORMATS`) that can go where it is (checked before long work)."""
    ext = os.path.splitext(str(path))[1].lower()
    if ext not in ANGLE_FORMATS:
        raise TrackingError(f"{path}: unknown angles format '{ext}'; write .csv, .npz, .c3d, .mot or .sto")
    check_output_path(path)


def write_angles(
    path: str | os.PathLike, model: MarkerModel, track: Track, degrees: bool = False, data: MarkerData | None = None
) -> None:
    """Write a Track by extension: .csv or .npz, OpenSim's .mot / .sto (always degrees; opensim_files), or a C3D of
    results (the recording `data`'s markers, the model's markers and the angles in degrees; marker_results).

    Raises:
        TrackingError: .c3d without `data` (the recording tracked), or a track not at its frames.
    """
    check_angles_path(path)
    ext = os.path.splitext(str(path))[1].lower()
    if ext == ".npz":
        write_angles_npz(path, model, track, degrees)
    elif ext == ".csv":
        write_angles_csv(path, model, track, degrees)
    elif ext == ".c3d":
        if data is None:
            raise TrackingError(f"{path}: a .c3d of results holds the recording's markers: give the recording tracked as `data`, "
                                "or write .csv, .npz, .mot or .sto")
        from .marker_results import write_results_c3d  # imports this module: loaded when asked for

        write_results_c3d(path, model, track, data)
    else:  # .mot or .sto
        from .opensim import write_mot, write_sto  # imports this module: loaded when asked for

        (write_mot if ext == ".mot" else write_sto)(path, model, track)


# calibrated YAML --------------------------------------------------------------------------------

_DECIMALS_M = 6  # lengths and offsets to 1e-6 m
_DECIMALS_RAD = 7  # angles to 1e-7 rad
_STD_DIGITS = 3  # significant digits of a std


def _metres(x: float) -> float:
    return round(float(x), _DECIMALS_M) + 0.0  # + 0.0: no "-0.0"


def _radians(x: float) -> float:
    return round(float(x), _DECIMALS_RAD) + 0.0


def _std(x: float) -> float:
    return float(f"{float(x):.{_STD_DIGITS}g}")


def _number(x: float) -> float:
    """A float kept readable: 6 significant digits."""
    return float(f"{float(x):.6g}")


def _flow(values) -> _FlowList:
    return _FlowList(values)


class _FlowList(list):
    """A list written in YAML flow style ([a, b, c])."""


class _Dumper(yaml.SafeDumper):
    """Safe YAML with short lists inline and mappings in insertion order."""


_Dumper.add_representer(_FlowList, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))


def calibrated_config_dict(result: CalibrationResult, path: str | os.PathLike, config: ModelConfig | None = None) -> dict[str, Any]:
    """The calibrated YAML as a mapping, for a file at `path`.

    Args:
        result: What `calibrate` returned; its model's config holds the calibrated values.
        path: Where the file goes: `urdf:` is written relative to its folder.
        config: The input model's config, whose name, joints, noise, rates and couplings are kept
            (default: the calibrated model's own, which carries them over unchanged).
    """
    calibrated = result.model.config
    config = calibrated if config is None else config
    folder = Path(path).resolve().parent
    try:
        urdf = os.path.relpath(calibrated.urdf, folder)
    except ValueError:  # another drive (Windows): keep it absolute
        urdf = str(calibrated.urdf)
    out: dict[str, Any] = {"name": config.name, "urdf": urdf}
    base = calibrated.base
    prior = base.prior
    out["base"] = {
        "link": base.link,
        "mode": base.mode,
        "prior": {
            "xyz": _flow(_metres(v) for v in prior.xyz),
            "rpy": _flow(_radians(v) for v in prior.rpy),
            "std_xyz": _flow(_std(v) for v in prior.std_xyz),
            "std_rot": _flow(_std(v) for v in prior.std_rot),
        },
    }
    out["joints"] = _flow(config.joints)
    if calibrated.segments:
        out["segments"] = [
            {
                "joint": s.joint,
                "axis": _flow(_number(a) for a in s.axis),
                "init": min(max(_metres(s.init), s.min), s.max),
                "min": float(s.min),
                "max": float(s.max),
                "std": _std(s.std),
            }
            for s in calibrated.segments
        ]
    out["markers"] = {
        m.name: {"link": m.link, "offset": _flow(_metres(v) for v in m.offset), "std": _std(m.std)} for m in calibrated.markers
    }
    names = [m.name for m in config.markers]
    stds = [_std(s) for s in calibrated.marker_std]  # the residuals' noise where they measured it
    marker_std: Any = stds[0] if len(set(stds)) == 1 else {n: s for n, s in zip(names, stds)}
    out["noise"] = {"marker_std": marker_std, "jerk_psd": {k: float(v) for k, v in config.jerk_psd.items()}}
    out["rates"] = {"predict_hz": float(config.predict_hz)}
    if config.couplings:
        out["couplings"] = [
            {"joint": c.joint, "follows": c.follows, "ratio": float(c.ratio), "std": float(c.std)} for c in config.couplings
        ]
    out["calibration"] = {
        "frames": _flow(int(i) for i in result.frames),
        "rms_m": {n: _metres(r) if math.isfinite(r) else float("nan") for n, r in zip(result.model.marker_names, result.rms_m)},
        "cost": _number(result.cost),
        "solver_s": round(float(result.solver_s), 3),
        "robust": result.robust,
        "noise_ratio": _number(result.noise_ratio),
        "unidentified": list(result.unidentified),
        "prior_decided": [n for n, flag in zip(result.model.params.names, result.prior_decided) if flag],
        "at_bound": [n for n, flag in zip(result.model.params.names, result.at_bound) if flag],
        "undetermined_joints": list(result.undetermined),
        "warnings": list(result.warnings),
        "recording_frames": int(result.recording_frames),
        "marker_std_prior_m": {n: float(s) for n, s in zip(names, config.marker_std)},
    }
    if calibrated.covariance is not None:
        parameter_names, matrix = calibrated.covariance
        keep = np.flatnonzero(np.diag(matrix) > 0)  # held parameters carry none
        out["calibration"]["parameter_names"] = [parameter_names[k] for k in keep]
        out["calibration"]["covariance"] = [_flow(float(f"{v:.10g}") + 0.0 for v in matrix[k, keep]) for k in keep]
    return out


def check_output_path(path: str | os.PathLike) -> Path:
    """The folder of an output file to write, or ArticError if the file cannot go there (checked before long work)."""
    target = Path(path)
    folder = target.resolve().parent
    if target.is_dir():
        raise ArticError(f"{target}: is a folder; give a file name such as calib.yaml")
    if not folder.is_dir():
        raise ArticError(f"{target}: folder {folder} does not exist; create it first")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ArticError(f"{target}: folder {folder} is not writable")
    return folder


def write_calibrated_yaml(path: str | os.PathLike, result: CalibrationResult, config: ModelConfig | None = None) -> None:
    """Write the calibrated model as a config YAML that `--config` loads back (DESIGN.md "Results out").

    The text is checked to load as a valid config before it is written, to a temporary file beside
    `path` that then replaces it: a failure leaves no partial file.

    Args:
        path: The YAML file to write.
        result: What `calibrate` returned.
        config: The input model's config (default: the calibrated model's, same keys kept).

    Raises:
        ArticError: the folder does not exist or the file cannot be written.
    """
    target = Path(path)
    check_output_path(target)
    data = calibrated_config_dict(result, target, config)
    header = f"# calibrated by artic-est from {len(result.frames)} frames; load with --config\n"
    text = header + yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=120)
    parse_config(yaml.safe_load(text), target.resolve())  # never write a file that would not load back
    with atomic_output(target) as temporary, open(temporary, "w", encoding="utf-8") as handle:
        handle.write(text)

