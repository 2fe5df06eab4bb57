"""What the whole-hand tests share (test_hand, tests/calibration): the hand and glove configs, the real glove excerpt
calibrated, tracking errors by joint class, the DIP ≈ 2/3 PIP gap."""

from __future__ import annotations

import numpy as np

from artic_est.body.model import MarkerModel
from artic_est.calibration import calibrate
from artic_est.sources import read_markers

from conftest import ROOT

HAND = ROOT / "plugins" / "hand" / "model.yaml"
GLOVE = ROOT / "plugins" / "hand" / "glove.yaml"
GLOVE_COUPLED = ROOT / "plugins" / "hand" / "glove_coupled.yaml"
EXCERPT = ROOT / "tests" / "data" / "qualisys_glove_excerpt.tsv"
FINGERS = ("index", "middle", "ring", "little")
SETTLE_S = 0.5  # convergence time skipped before scoring
# Filter RMSE bounds after SETTLE_S on a 4 s, 240 Hz, 3 mm, 10 % occlusion recording with the true
# model [deg] (measured on seeds 0-5: at most 2.2, 3.3, 9.1, 18.8, 2.3, 7.4, 14.6; the DIP / IP are
# seen by one distal marker ~11 mm from the joint, so 3 mm of noise is ~15 deg in a single frame).
TRACKING_RMSE_DEG = {"mcp_abd": 4.0, "mcp_flex": 5.0, "_pip": 12.0, "_dip": 22.0, "thumb_cmc": 4.0, "thumb_mcp": 10.0, "thumb_ip": 18.0}


def rmse_by_class(model: MarkerModel, errors: np.ndarray) -> dict[str, float]:
    """The largest RMSE [deg] of the joints of each class of `TRACKING_RMSE_DEG` (the thumb's apart) over errors (K, nv)."""
    names = model.tangent_names
    rmse = np.sqrt(np.mean(errors**2, axis=0))
    def of_class(key: str, joint: str) -> bool:
        return key in joint and (key.startswith("thumb") or not joint.startswith("thumb"))

    return {
        key: float(np.degrees(max(rmse[names.index(j)] for j in model.joint_names if of_class(key, j))))
        for key in TRACKING_RMSE_DEG
    }


def glove_calibrated():
    """The glove model, the real excerpt (200 frames at 100 Hz, mm) and its calibration on 15 frames."""
    glove = MarkerModel.from_yaml(GLOVE)
    data = read_markers(EXCERPT, names=glove.marker_names)
    return glove, data, calibrate(glove, data.markers, frames=15)


def dip_pip_gap(model: MarkerModel, qs: np.ndarray) -> float:
    """Mean |DIP - 0.667 PIP| [rad] over the four fingers and poses qs (N, nq)."""
    angles = np.array([model.joint_values(q) for q in qs])
    pip = angles[:, [model.joint_names.index(f"{f}_pip") for f in FINGERS]]
    dip = angles[:, [model.joint_names.index(f"{f}_dip") for f in FINGERS]]
    return float(np.mean(np.abs(dip - 0.667 * pip)))
