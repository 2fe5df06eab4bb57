"""Validation of a config mapping into a `ModelConfig`: each section checked against the URDF, with the fix named."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .checker import _Checker
from .schema import (
    BASE_KEYS,
    COUPLING_KEYS,
    DEFAULT_BASE_XYZ_JERK_PSD,
    DEFAULT_JERK_PSD,
    DEFAULT_MARKER_STD_M,
    DEFAULT_OFFSET_STD_M,
    DEFAULT_PREDICT_HZ,
    DEFAULT_PRISMATIC_JERK_PSD,
    MARKER_KEYS,
    NOISE_KEYS,
    PRIOR_KEYS,
    RATES_KEYS,
    SEGMENT_KEYS,
    TOP_KEYS,
    BaseConfig,
    BasePrior,
    CouplingConfig,
    MarkerConfig,
    ModelConfig,
    SegmentConfig,
    vec3,
)
from .urdf import UrdfInfo, read_urdf


def parse_config(data: dict, path: Path | None) -> ModelConfig:
    """Validate a config mapping; relative paths are relative to `path`'s folder."""
    check = _Checker(path if path is not None else "config")
    check.keys(data, TOP_KEYS, "")
    if "urdf" not in data:
        check.fail("urdf", "missing; write the URDF file's path, relative to this file")
    if not isinstance(data["urdf"], str):
        check.fail("urdf", f"{data['urdf']!r} is not a path; write the URDF file's path")
    urdf = Path(data["urdf"])
    if not urdf.is_absolute():
        urdf = (path.parent if path is not None else Path.cwd()) / urdf
    try:
        info = read_urdf(urdf.resolve())
    except ConfigError as exc:
        raise ConfigError(f"{check.path}: urdf: {exc}") from None

    base = _parse_base(check, data.get("base", {}), info)
    movable = info.movable_joints
    joints_value = data.get("joints")
    if joints_value is None:
        joints = movable
    else:
        if not isinstance(joints_value, list) or not joints_value:
            check.fail("joints", "expected a non-empty list of joint names; omit the key to track every movable joint")
        joints = tuple(check.name_in(j, movable, f"joints[{i}]", "movable joint") for i, j in enumerate(joints_value))
        if len(set(joints)) != len(joints):
            check.fail("joints", "lists a joint twice; list each once")
    segments = tuple(_parse_segment(check, s, i, joints, info) for i, s in enumerate(_list(check, data, "segments")))
    if len({s.joint for s in segments}) != len(segments):
        check.fail("segments", "two segments on the same joint; give one per joint")
    markers = _parse_markers(check, data.get("markers"), info)
    noise = check.keys(data.get("noise", {}) or {}, NOISE_KEYS, "noise")
    marker_std = _parse_marker_std(check, noise.get("marker_std", DEFAULT_MARKER_STD_M), markers)
    jerk_psd = _parse_jerk(check, noise.get("jerk_psd", DEFAULT_JERK_PSD), joints, info)
    rates = check.keys(data.get("rates", {}) or {}, RATES_KEYS, "rates")
    predict_hz = check.number(rates.get("predict_hz", DEFAULT_PREDICT_HZ), "rates.predict_hz")
    if predict_hz <= 0:
        check.fail("rates.predict_hz", f"{predict_hz} is not positive; write a rate in Hz such as 1000")
    couplings = tuple(_parse_coupling(check, c, i, joints) for i, c in enumerate(_list(check, data, "couplings")))
    calibration = data.get("calibration")
    if calibration is not None and not isinstance(calibration, dict):
        check.fail("calibration", "expected the mapping a calibration writes; delete the key")
    covariance = _parse_covariance(check, calibration) if calibration is not None else None
    name = data.get("name", path.stem if path is not None else info.path.stem)
    return ModelConfig(
        name=str(name),
        urdf=info.path,
        urdf_info=info,
        base=base,
        joints=joints,
        segments=segments,
        markers=markers,
        marker_std=marker_std,
        jerk_psd=jerk_psd,
        predict_hz=predict_hz,
        couplings=couplings,
        calibration=calibration,
        source=path,
        covariance=covariance,
    )


def _parse_covariance(check: _Checker, calibration: dict) -> tuple[tuple[str, ...], np.ndarray] | None:
    """`calibration.covariance` with `calibration.parameter_names`: a symmetric positive semi-definite
    matrix (the directions left to the priors have none: `identifiability.identifiable_covariance`)
    whose held parameters (zero variance) have zero rows."""
    if "covariance" not in calibration:
        return None
    names = calibration.get("parameter_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
        check.fail(
            "calibration.parameter_names",
            "give the list of parameter names (each once) the covariance's rows follow, as calibrate writes it",
        )
    rows = calibration["covariance"]
    n = len(names)
    if not isinstance(rows, list) or len(rows) != n or not all(isinstance(r, list) and len(r) == n for r in rows):
        check.fail(
            "calibration.covariance", f"is not a {n} x {n} list of rows (one per parameter name); re-run calibrate or delete the key"
        )
    matrix = np.array([[check.number(v, f"calibration.covariance[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(rows)])
    scale = float(np.max(np.abs(matrix))) if n else 0.0
    if not np.allclose(matrix, matrix.T, rtol=1e-6, atol=1e-12 * scale):
        check.fail("calibration.covariance", "is not symmetric; re-run calibrate or delete the key")
    held = np.diag(matrix) == 0
    if np.any(matrix[held] != 0):
        check.fail(
            "calibration.covariance",
            f"parameter '{names[int(np.flatnonzero(held)[0])]}' has zero variance but non-zero covariances; "
            "re-run calibrate or delete the key",
        )
    if n and np.linalg.eigvalsh(matrix).min() < -1e-7 * scale:  # rounding of a semi-definite matrix
        check.fail(
            "calibration.covariance",
            "is not positive semi-definite (a variance is negative or the matrix was edited); re-run calibrate or delete the key",
        )
    return tuple(names), matrix


def _list(check: _Checker, data: dict, key: str) -> list:
    value = data.get(key) or []
    if not isinstance(value, list):
        check.fail(key, "expected a list of mappings (YAML '- {...}' items)")
    return value


def _parse_base(check: _Checker, value: Any, info: UrdfInfo) -> BaseConfig:
    value = check.keys(value or {}, BASE_KEYS, "base")
    link = value.get("link", info.root)
    if link not in info.links:
        check.name_in(link, info.links, "base.link", "link")
    if link != info.root:
        check.fail("base.link", f"'{link}' is not the URDF's root link; write '{info.root}'")
    mode = value.get("mode", "fixed")
    if mode not in ("fixed", "floating"):
        check.fail("base.mode", f"'{mode}' is not a base mode; write 'fixed' or 'floating'")
    prior = check.keys(value.get("prior", {}) or {}, PRIOR_KEYS, "base.prior")
    defaults = BasePrior()
    std_xyz = check.vector_or_scalar(prior.get("std_xyz", defaults.std_xyz), "base.prior.std_xyz")
    std_rot = check.vector_or_scalar(prior.get("std_rot", defaults.std_rot), "base.prior.std_rot")
    for key, stds in (("std_xyz", std_xyz), ("std_rot", std_rot)):
        for i, s in enumerate(stds):
            check.std(s, f"base.prior.{key}[{i}]")
    return BaseConfig(
        link=link,
        mode=mode,
        prior=BasePrior(
            xyz=vec3(check.vector(prior.get("xyz", defaults.xyz), "base.prior.xyz")),
            rpy=vec3(check.vector(prior.get("rpy", defaults.rpy), "base.prior.rpy")),
            std_xyz=std_xyz,
            std_rot=std_rot,
        ),
    )


def _parse_segment(check: _Checker, value: Any, i: int, joints: tuple[str, ...], info: UrdfInfo) -> SegmentConfig:
    where = f"segments[{i}]"
    value = check.keys(value, SEGMENT_KEYS, where)
    for key in SEGMENT_KEYS:
        if key not in value:
            check.fail(f"{where}.{key}", f"missing; a segment needs {list(SEGMENT_KEYS)}")
    joint = value["joint"]
    if joint not in joints:
        check.name_in(joint, info.movable_joints, f"{where}.joint", "movable joint")
        check.fail(f"{where}.joint", f"'{joint}' is not tracked; add it to joints: {list(joints)}")
    axis = check.vector(value["axis"], f"{where}.axis")
    norm = math.sqrt(sum(a * a for a in axis))
    if norm < 1e-9:
        check.fail(f"{where}.axis", "is the zero vector; write a non-zero direction such as [1, 0, 0]")
    lo, hi = check.number(value["min"], f"{where}.min"), check.number(value["max"], f"{where}.max")
    init = check.number(value["init"], f"{where}.init")
    if lo > hi:
        check.fail(f"{where}.min", f"min {lo} > max {hi}; swap them")
    if not lo <= init <= hi:
        check.fail(f"{where}.init", f"init {init} is outside [min {lo}, max {hi}]; move it inside")
    return SegmentConfig(joint, vec3(a / norm for a in axis), init, lo, hi, check.std(value["std"], f"{where}.std"))


def _parse_markers(check: _Checker, value: Any, info: UrdfInfo) -> tuple[MarkerConfig, ...]:
    urdf_markers = {name: (link, offset) for name, link, offset in info.marker_links}
    if value is None:
        if not info.marker_links:
            check.fail("markers", f"no markers: the config has no 'markers:' and {info.path} has no 'marker_<name>' links; add either")
        return tuple(MarkerConfig(name, link, offset) for name, link, offset in info.marker_links)
    if not isinstance(value, dict) or not value:
        check.fail("markers", "no markers; write a mapping 'name: {link: ..., offset: [x, y, z], std: 0.01}'")
    markers = []
    for name, spec in value.items():
        where = f"markers.{name}"
        spec = check.keys(spec, MARKER_KEYS, where)
        if "link" not in spec:
            if name not in urdf_markers:
                check.fail(f"{where}.link", "missing; write the link the marker sits on")
            spec = {"link": urdf_markers[name][0], "offset": list(urdf_markers[name][1]), **spec}
        link = check.name_in(spec["link"], info.links, f"{where}.link", "link")
        offset = check.vector(spec.get("offset", [0.0, 0.0, 0.0]), f"{where}.offset")
        markers.append(MarkerConfig(str(name), link, vec3(offset), check.std(spec.get("std", DEFAULT_OFFSET_STD_M), f"{where}.std")))
    return tuple(markers)


def _parse_marker_std(check: _Checker, value: Any, markers: tuple[MarkerConfig, ...]) -> tuple[float, ...]:
    names = tuple(m.name for m in markers)
    if isinstance(value, dict):
        for key in value:
            check.name_in(key, names, f"noise.marker_std.{key}", "marker")
        default = DEFAULT_MARKER_STD_M
        stds = tuple(check.std(value.get(n, default), f"noise.marker_std.{n}") for n in names)
    else:
        stds = (check.std(value, "noise.marker_std"),) * len(names)
    for n, s in zip(names, stds):
        if s == 0:
            check.fail(f"noise.marker_std.{n}", "is 0; a measurement needs a positive noise std in m such as 0.003")
    return stds


def _parse_jerk(check: _Checker, value: Any, joints: tuple[str, ...], info: UrdfInfo) -> dict[str, float]:
    def default(joint: str) -> float:
        return DEFAULT_PRISMATIC_JERK_PSD if info.joints[joint].type == "prismatic" else DEFAULT_JERK_PSD

    valid = joints + ("base_xyz", "base_rot")
    if isinstance(value, dict):
        for key in value:
            check.name_in(key, valid, f"noise.jerk_psd.{key}", "tracked joint or base key")
        psd = {j: value.get(j, default(j)) for j in joints}
        psd["base_xyz"] = value.get("base_xyz", DEFAULT_BASE_XYZ_JERK_PSD)
        psd["base_rot"] = value.get("base_rot", DEFAULT_JERK_PSD)
    else:
        psd = {j: value for j in joints}
        psd["base_xyz"], psd["base_rot"] = DEFAULT_BASE_XYZ_JERK_PSD, value
    out = {k: check.number(v, f"noise.jerk_psd.{k}") for k, v in psd.items()}
    for k, v in out.items():
        if v <= 0:
            check.fail(f"noise.jerk_psd.{k}", f"{v} is not positive; write a spectral density such as 2.0e4")
    return out


def _parse_coupling(check: _Checker, value: Any, i: int, joints: tuple[str, ...]) -> CouplingConfig:
    where = f"couplings[{i}]"
    value = check.keys(value, COUPLING_KEYS, where)
    joint = check.name_in(value.get("joint"), joints, f"{where}.joint", "tracked joint")
    follows = check.name_in(value.get("follows"), joints, f"{where}.follows", "tracked joint")
    std = check.std(value.get("std", 0.1), f"{where}.std")
    if std == 0:
        check.fail(f"{where}.std", "is 0; a soft coupling needs a positive std in rad such as 0.1")
    return CouplingConfig(joint, follows, check.number(value.get("ratio", 2.0 / 3.0), f"{where}.ratio"), std)
