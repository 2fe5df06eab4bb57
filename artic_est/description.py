"""A model as plain data (what `artic-est check --json` prints): its joints, markers, parameters and base."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .model import MarkerModel


def describe(model: MarkerModel) -> dict[str, Any]:
    """The model as plain data, JSON-ready.

    Args:
        model: The model to describe.

    Returns:
        A dict with `name`, `urdf`, `base` ({link, mode}), `nq`, `nv`, and three lists:
        `joints` (name, type, idx_q, idx_v, lower / upper in [m] or [rad], None when unbounded, unit),
        `markers` (name, link, offset_m [m], std_m: the offset's prior std [m], noise_std_m [m]) and
        `parameters` (name, value, lower, upper (None when unbounded), std, unit).
    """
    pm = model.pin_model
    joints = []
    for name in model.joint_names:
        joint = pm.joints[pm.getJointId(name)]
        kind = model.config.urdf_info.joints[name].type
        i = joint.idx_q
        bounded = joint.nq == 1 and np.isfinite(model.lower[i])
        joints.append(
            {
                "name": name,
                "type": kind,
                "idx_q": i,
                "idx_v": joint.idx_v,
                "lower": float(model.lower[i]) if bounded else None,
                "upper": float(model.upper[i]) if bounded else None,
                "unit": "m" if kind == "prismatic" else "rad",
            }
        )
    markers = [
        {"name": m.name, "link": m.link, "offset_m": list(m.offset), "std_m": m.std, "noise_std_m": float(s)}
        for m, s in zip(model.config.markers, model.marker_std)
    ]
    prm = model.params
    parameters = [
        {
            "name": n,
            "value": float(v),
            "lower": None if not np.isfinite(lo) else float(lo),
            "upper": None if not np.isfinite(hi) else float(hi),
            "std": float(s),
            "unit": u,
        }
        for n, v, lo, hi, s, u in zip(prm.names, prm.values, prm.lower, prm.upper, prm.std, prm.units)
    ]
    return {
        "name": model.config.name,
        "urdf": str(model.config.urdf),
        "base": {"link": model.config.base.link, "mode": model.config.base.mode},
        "nq": model.nq,
        "nv": model.nv,
        "joints": joints,
        "markers": markers,
        "parameters": parameters,
    }
