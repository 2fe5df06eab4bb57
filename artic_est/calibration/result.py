"""What a calibration returns: `CalibrationResult` (estimates, posterior, diagnostics, its summary table) and
`calibrated_model`, the model that carries the estimates into a config."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..body.joints import DISPLAY
from ..body.model import MarkerModel
from ..config import vec3
from .identifiability import Direction

Array = npt.NDArray[np.float64]

NOISE_FLOOR = 0.5  # the calibrated model's marker noise is at least this share of the configured one


@dataclass(frozen=True)
class CalibrationResult:
    """What `calibrate` found. P parameters (`model.params.names` order), N frames, M markers.

    Attributes:
        model: The calibrated model: its parameters' values are the estimates and their prior
            stds the posterior stds (what `write_calibrated_yaml` writes).
        params: Estimated parameters (P,) [m] or [rad] (base rotation: rotation vector of the
            deviation from the input model's prior rotation).
        std: Posterior std (P,) (0 for held parameters).
        initial: The starting parameters (P,) (the input model's `p`).
        prior: The prior means (P,) (the input model's `params.values`).
        covariance: Posterior covariance of the parameters (P, P).
        information: The Fisher information of the markers and couplings on the parameters
            (P, P), poses eliminated (the priors on p excluded).
        at_bound: (P,) True where the estimate sits on a bound (its std ignores the bound).
        prior_decided: (P,) True where a parameter moves much along an `unidentified` direction.
        frames: Indices (N,) of the recording's frames used.
        q: Configurations (N, nq) of those frames.
        rms_m: RMS marker residual (M,) [m] over the frames where the marker is seen (NaN if never).
        cost: Final cost (robust marker cost + priors, 1/2 Σ r² convention) [-].
        solver_s: Wall time of the whole calibration [s].
        unidentified: The directions the data leaves to the priors, one line each.
        directions: The same as `identifiability.Direction` values.
        warnings: One line each: residuals off the configured noise, the joints the markers do
            not determine frame by frame (one line), a joint that barely moves, an unseen
            marker, a bound hit.
        joint_motion: Range of motion (n_joints,) of each tracked joint over the frames, noise
            removed (`_joint_motion`) [rad] or [m]: noisy poses alone do not make a joint look as
            if it moved.
        undetermined: Tracked joints whose value one frame's markers (and couplings) do not
            determine (`_undetermined_joints`).
        noise_ratio: sqrt(chi-square / degrees of freedom) of the whitened residuals at the
            optimum: about 1 when `noise.marker_std` is the data's noise.
        weights: Final robust weights (N, M) (1 for least squares, 0 where not seen).
        robust: The robust loss used, or None.
        iterations: Jacobian evaluations of the solver.
        filter_covariance: The posterior covariance (P, P) without the directions left to the
            priors (`identifiability.identifiable_covariance`): what the calibrated YAML carries
            into the filter.
        marker_std_m: Each marker's noise std (M,) [m] as its residuals measure it (robust: the
            median squared residual, corrected for what the pose fit absorbs; NaN if never seen).
        recording_frames: Frames of the whole recording whose filter likelihood the parameters
            maximise (`frames="all"` with times: `calibration.recording`), 0 when only `frames`
            were used.
    """

    model: MarkerModel
    params: Array
    std: Array
    initial: Array
    prior: Array
    covariance: Array
    information: Array
    at_bound: npt.NDArray[np.bool_]
    prior_decided: npt.NDArray[np.bool_]
    frames: npt.NDArray[np.int64]
    q: Array
    rms_m: Array
    cost: float
    solver_s: float
    unidentified: list[str]
    directions: tuple[Direction, ...]
    warnings: list[str]
    joint_motion: Array
    undetermined: tuple[str, ...]
    noise_ratio: float
    weights: Array
    robust: str | None
    iterations: int
    filter_covariance: Array
    marker_std_m: Array
    recording_frames: int = 0

    def summary(self) -> str:
        """A table: parameter, initial, calibrated, ±std, unit (mm for m, deg for rad) and flags."""
        prm = self.model.params
        lines = [f"{'parameter':<24} {'initial':>10} {'calibrated':>11} {'±std':>9}  unit  flags"]
        for k, name in enumerate(prm.names):
            scale, unit = DISPLAY[prm.units[k]]
            flags = [
                flag
                for flag, on in (
                    ("held", self.covariance[k, k] == 0), ("prior-decided", self.prior_decided[k]), ("at bound", self.at_bound[k])
                )
                if on
            ]
            lines.append(
                f"{name:<24} {self.initial[k] * scale:10.2f} {self.params[k] * scale:11.2f} "
                f"{self.std[k] * scale:9.2f}  {unit:<4}  {', '.join(flags)}"
            )
        lines.append("")
        refined = f", refined over all {self.recording_frames} frames of the recording" if self.recording_frames else ""
        lines.append(f"{len(self.frames)} frames{refined}, cost {self.cost:.1f}, {self.solver_s:.2f} s")
        lines.append("marker noise [mm]: " + ", ".join(f"{n} {1000 * s:.2f}" for n, s in zip(self.model.marker_names, self.marker_std_m)))
        names = self.model.marker_names
        lines.append("rms residual [mm]: " + ", ".join(f"{n} {1000 * r:.1f}" for n, r in zip(names, self.rms_m)))
        if self.unidentified:
            lines.append("directions the markers cannot tell (the priors decide them):")
            lines += [f"  {d}" for d in self.unidentified]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def calibrated_model(
    model: MarkerModel, p: Array, covariance: Array, filter_covariance: Array | None = None, marker_std: Array | None = None,
    recording_frames: int = 0,
) -> MarkerModel:
    """The model whose config holds the estimates `p` (P,) as initial values and posterior stds as prior stds.

    A fixed base's prior becomes the estimated pose (R_prior·exp(r) as rpy, r reset to 0), its
    rotation std that of the rotation vector about the new prior (J_r(r) Σ_r J_r'). A marker's
    single std is the largest posterior std of its three offset coordinates. `filter_covariance`
    (P, P), re-expressed the same way, becomes the model's `param_covariance`; `marker_std` (M,)
    [m], where finite, its noise (at least `NOISE_FLOOR` of the configured one). Its config's
    `calibration` says `recording_frames` (0: a joint solve on N frames), as the calibrated YAML does.
    """
    cfg = model.config
    prm = model.params
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    values = p.copy()
    changes: dict[str, Any] = {}  # ModelConfig fields by name
    if not model.floating:
        r = p[3:6]
        rotation = pin.rpy.rpyToMatrix(np.array(cfg.base.prior.rpy)) @ pin.exp3(r)
        jr = pin.Jexp3(r)
        std_rot = np.sqrt(np.maximum(np.diag(jr @ covariance[3:6, 3:6] @ jr.T), 0.0))
        std_rot[prm.std[3:6] == 0] = 0.0  # a held rotation stays held
        prior = replace(
            cfg.base.prior,
            xyz=vec3(p[0:3]),
            rpy=vec3(pin.rpy.matrixToRpy(rotation)),
            std_xyz=vec3(std[0:3]),
            std_rot=vec3(std_rot),
        )
        changes["base"] = replace(cfg.base, prior=prior)
        values[3:6] = 0.0
        if filter_covariance is not None:
            turn = np.eye(len(p))
            turn[3:6, 3:6] = jr
            filter_covariance = turn @ filter_covariance @ turn.T
    changes["calibration"] = {"recording_frames": int(recording_frames)}
    changes["segments"] = tuple(
        replace(s, init=float(v), std=float(e)) for s, v, e in zip(cfg.segments, p[prm.segments], std[prm.segments])
    )
    offsets, offset_std = p[prm.offsets].reshape(-1, 3), std[prm.offsets].reshape(-1, 3)
    changes["markers"] = tuple(
        replace(m, offset=vec3(o), std=float(e.max())) for m, o, e in zip(cfg.markers, offsets, offset_std)
    )
    if marker_std is not None:  # at most halving the configured noise: the frames used fit better than the others will
        changes["marker_std"] = tuple(
            max(float(s), NOISE_FLOOR * c) if np.isfinite(s) and s > 0 else c for s, c in zip(marker_std, cfg.marker_std)
        )
    covariance_out = None if filter_covariance is None else 0.5 * (filter_covariance + filter_covariance.T)
    return model.with_params(values, covariance=covariance_out, **changes)
