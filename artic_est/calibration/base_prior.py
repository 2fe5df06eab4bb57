"""Where the data put a fixed base: a prior far from it is re-centred there (recordings come in the capture frame)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..body.ik import align_base, solve_ik
from ..body.model import MarkerModel
from ..config import vec3

Array = npt.NDArray[np.float64]

_BASE_PRIOR_SIGMAS = 3.0  # a prior further than this many stds from the data's base pose is re-centred ...
_BASE_PRIOR_FIT_NOISES = 3.0  # ... unless the markers fit with the base at the prior to this many marker stds (RMS)
_BASE_ALIGN_FRAMES = 8
_BASE_ALIGN_STARTS = 6


def _base_prior_from_data(model: MarkerModel, markers: Array) -> tuple[MarkerModel, str | None]:
    """A copy of the model; for a fixed base whose prior lies far from where the markers put it, re-centred there.

    Recordings come in the capture system's frame, rarely the URDF's. The model is solved as if its
    base were floating (IK from rigidly aligned starts, the best of several joint starts) on a few
    frames; the root pose that fits best is compared with `base.prior`. When the markers do not fit
    with the base at the prior (RMS above `_BASE_PRIOR_FIT_NOISES` marker stds: a tight, calibrated
    prior is meant even where the aligned root, weakly told about the finger's axis, lies many of
    its stds away) and the root is beyond `_BASE_PRIOR_SIGMAS` stds, the prior cannot be meant:
    its mean moves there (stds kept), with a warning.
    """
    prm = model.params
    if model.floating or prm.base.stop == prm.base.start:
        return model.with_params(model.p), None
    visible = ~np.isnan(markers).any(axis=2)
    candidates = np.flatnonzero(visible.sum(axis=1) >= 3)
    if candidates.size == 0:
        return model.with_params(model.p), None
    config = model.config
    floating = MarkerModel(replace(config, base=replace(config.base, mode="floating"), covariance=None), model.p[prm.base.stop :])
    rng = np.random.default_rng(0)
    best_rms, best_root = np.inf, None
    fixed_rms = []  # per frame, the best fit with the base at its prior
    for k in candidates[np.linspace(0, candidates.size - 1, min(_BASE_ALIGN_FRAMES, candidates.size)).astype(int)]:
        starts = [floating.neutral()] + [floating.random_configuration(rng, margin=0.1) for _ in range(_BASE_ALIGN_STARTS - 1)]
        for q0 in starts:
            fit = solve_ik(floating, markers[k], q0=align_base(floating, markers[k], q0))
            if fit.rms_m < best_rms:
                best_rms, best_root = fit.rms_m, pin.XYZQUATToSE3(fit.q[:7])
        fixed_rms.append(min(solve_ik(model, markers[k], q0=q0[7:]).rms_m for q0 in starts))
    assert best_root is not None  # some candidate frame's fit has a finite RMS
    if np.median(fixed_rms) <= _BASE_PRIOR_FIT_NOISES * float(np.max(model.marker_std)):
        return model.with_params(model.p), None  # the markers fit with the base at its prior: it is meant
    prior = config.base.prior
    prior_rot = pin.rpy.rpyToMatrix(np.array(prior.rpy))
    offset = np.abs(best_root.translation - np.array(prior.xyz)) / np.maximum(prior.std_xyz, 1e-12)
    turn = np.abs(pin.log3(prior_rot.T @ best_root.rotation)) / np.maximum(prior.std_rot, 1e-12)
    sigmas = max(offset.max(), turn.max())
    if sigmas <= _BASE_PRIOR_SIGMAS:
        return model.with_params(model.p), None
    xyz = vec3(best_root.translation)
    rpy = vec3(pin.rpy.matrixToRpy(best_root.rotation))
    values = model.p.copy()
    values[0:3], values[3:6] = xyz, 0.0
    moved = model.with_params(values, base=replace(config.base, prior=replace(prior, xyz=xyz, rpy=rpy)))
    warning = (
        f"base.prior: the markers put the base at xyz {np.round(xyz, 3).tolist()} m, rpy {np.round(rpy, 3).tolist()} rad, "
        f"{sigmas:.0f} stds from the prior: the prior is centred there (its stds kept); "
        "write the capture frame's base pose in base.prior to silence this"
    )
    return moved, warning
