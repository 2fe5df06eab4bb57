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
    table = model.joint_table
    joints = []
    for n, name in enumerate(table.names):
        bounded = np.isfinite(table.lower[n])  # never for a continuous joint
        joints.append(
            {
                "name": name,
                "type": table.kinds[n],
                "idx_q": int(table.q_index[n]),
                "idx_v": int(table.v_index[n]),
                "lower": float(table.lower[n]) if bounded else None,
                "upper": float(table.upper[n]) if bounded else None,
                "unit": table.units[n],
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
