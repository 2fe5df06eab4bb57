"""Diagnostics of a joint solve: each marker's noise, the residuals' noise level, each joint's motion and the
joints the markers leave undetermined, with their warnings.

Per joint, its per-frame std given p (markers and couplings, at the residuals' noise level,
median over the frames): joints it leaves undetermined (std at least that of a uniform spread
over the limits) get one line, the others a warning when their motion beyond that noise is small.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from ..body.model import MarkerModel
from .problem import _Problem

Array = npt.NDArray[np.float64]

_NOISE_RATIO_WARNING = 1.5  # residuals this many times larger or smaller than the configured noise get a warning


def _noise_ratio(problem: _Problem, residuals: Array, pseudo: float) -> float:
    """The residuals' own noise level: sqrt(chi-square / degrees of freedom), 1 when noise.marker_std is right.

    Args:
        residuals: Unweighted marker residuals (K, 3) [m] at the optimum.
        pseudo: The couplings' and priors' cost there, 1/2 Σ r² [-].
    """
    weighted = residuals * problem.row_scale()[:, None]
    return float(np.sqrt((float(np.sum(weighted**2)) + 2.0 * pseudo) / (problem.n_rows - problem.n_x)))


def _noise_warnings(model: MarkerModel, noise_ratio: float) -> list[str]:
    """A warning when the residuals are more than `_NOISE_RATIO_WARNING` times off the configured noise."""
    if 1.0 / _NOISE_RATIO_WARNING < noise_ratio < _NOISE_RATIO_WARNING:
        return []
    configured = float(np.median(model.marker_std))
    return [
        f"the marker residuals are {noise_ratio:.2f} x the configured noise (about {1000 * noise_ratio * configured:.1f} mm "
        f"against noise.marker_std {1000 * configured:.1f} mm): the posterior stds assume the configured noise, the "
        "joint motion checks use the residuals' level; "
        + (
            "set noise.marker_std nearer the data's" if noise_ratio < 1
            else "check noise.marker_std, outliers (robust loss) or the model"
        )
    ]


def _joint_diagnostics(
    model: MarkerModel, qs: Array, pose_var: Array, noise_ratio: float, min_range_rad: float
) -> tuple[Array, npt.NDArray[np.bool_], list[str]]:
    """Each joint's motion (n_joints,) over poses qs (N, nq) and whether the markers leave it undetermined
    (n_joints,), at the residuals' noise level (each pose's variance pose_var (N, nv) times noise_ratio²);
    the noise-level and motion warnings."""
    # per-frame pose noise at the residuals' level; the median: a few near-blind frames must not hide the motion
    noise_var = noise_ratio**2 * np.median(pose_var, axis=0)  # (nv,)
    motion = _joint_motion(model, qs, noise_var)
    undetermined = _undetermined_joints(model, noise_var)
    warnings = _noise_warnings(model, noise_ratio) + _motion_warnings(model, motion, undetermined, min_range_rad)
    return motion, undetermined, warnings


def _marker_rms(problem: _Problem, residuals: Array) -> tuple[Array, list[str]]:
    """Each marker's RMS residual (M,) [m] over the frames where it is seen (NaN if never) from the residuals (K, 3) [m],
    and a warning naming the markers the frames used never see."""
    model = problem.model
    count = np.bincount(problem.marker_of, minlength=model.n_markers)
    square = np.bincount(problem.marker_of, np.sum(residuals**2, axis=1), minlength=model.n_markers)
    rms = np.where(count > 0, np.sqrt(square / np.maximum(count, 1)), np.nan)
    unseen = [n for n, c in zip(model.marker_names, count) if c == 0]
    if not unseen:
        return rms, []
    return rms, [f"markers {unseen} are not seen in the frames used: their offsets stay at the prior"]


def _marker_noise(problem: _Problem, x: Array, residuals: Array) -> Array:
    """Each marker's noise std (M,) [m] from its residuals (K, 3) at the optimum, robustly.

    An observation's squared residual has expectation σ² (3 - l_k), l_k its leverage (the share of
    its 3 coordinates its frame's pose absorbs: the trace of its rows of J A^-1 J', A = J'J of the
    frame). σ_m² = median_k(|r_k|² / (3 - l_k)) · 3 / median(χ²₃) over the marker's observations:
    an outlier moves a median little.
    """
    jq, _ = problem.frame_jacobians(x, limits=False)  # (N, 3M + n_c, nv), whitened rows
    a = jq.transpose(0, 2, 1) @ jq
    m = problem.model.n_markers
    rows = jq[:, : 3 * m].reshape(problem.n_frames, m, 3, problem.nv)
    a_pinv = np.linalg.pinv(a, rcond=1e-10, hermitian=True)  # (N, nv, nv)
    leverage = np.einsum("fmkv,fvw,fmkw->fm", rows, a_pinv, rows)[problem.frame_of, problem.marker_of]  # (K,)
    ratio = np.sum(residuals**2, axis=1) / np.maximum(3.0 - leverage, 0.5)
    median_chi2 = float(chi2.ppf(0.5, 3)) / 3.0
    out = np.full(m, np.nan)
    for k in range(m):
        mine = problem.marker_of == k
        if mine.any():
            out[k] = np.sqrt(np.median(ratio[mine]) / median_chi2)
    return out


def _joint_spans(model: MarkerModel) -> Array:
    """Width (n_joints,) of each tracked joint's limits [rad] or [m].

    2π for a continuous joint, the body's size for an unbounded prismatic one.
    """
    table = model.joint_table
    out = table.span.copy()
    for n in np.flatnonzero(~np.isfinite(out)):  # `size_m` only where needed: it runs the kinematics
        out[n] = model.size_m if table.prismatic[n] else 2.0 * np.pi
    return out


def _undetermined_joints(model: MarkerModel, noise_var: Array) -> npt.NDArray[np.bool_]:
    """(n_joints,) True where the markers do not determine a joint frame by frame.

    That is, its typical per-frame std given the parameters (noise_var (nv,), markers and
    couplings) is at least that of a uniform spread over its limits, span / sqrt(12): one frame's
    markers tell no more about it than its limits do.
    """
    std = np.sqrt(noise_var[model.joint_table.v_index])
    return std >= _joint_spans(model) / np.sqrt(12.0)


def _joint_motion(model: MarkerModel, qs: Array, noise_var: Array) -> Array:
    """Range of motion (n_joints,) of each tracked joint over poses qs (N, nq), the pose noise variance noise_var (nv,) removed.

    sqrt(12 max(0, var(estimates) - c noise_var)): the width of a uniform spread with the
    variance the motion itself has, c = 1 + 2 sqrt(2 / (N - 1)) the two-sigma top of the sample
    variance that noise alone gives (so noisy poses do not pass for motion). Angles of continuous
    joints about their circular mean.
    """
    table = model.joint_table
    values = np.array([model.joint_values(q) for q in qs])  # (N, n_joints)
    out = np.empty(len(table))
    for n in range(len(table)):
        v = values[:, n]
        if table.continuous[n]:  # about the circular mean
            mean = np.arctan2(np.sin(v).mean(), np.cos(v).mean())
            v = np.angle(np.exp(1j * (v - mean)))
        noise = noise_var[table.v_index[n]]
        spread = np.var(v, ddof=1) - (1.0 + 2.0 * np.sqrt(2.0 / (len(v) - 1))) * noise if len(v) > 1 else 0.0
        out[n] = np.sqrt(12.0 * max(spread, 0.0))
    return out


def _motion_warnings(model: MarkerModel, ranges: Array, undetermined: npt.NDArray[np.bool_], min_range_rad: float) -> list[str]:
    """One line for the joints the markers do not determine frame by frame, one warning per other joint that barely moves."""
    warnings = []
    if undetermined.any():
        names = ", ".join(name for name, flag in zip(model.joint_names, undetermined) if flag)
        warnings.append(
            f"joints not determined frame by frame by the markers (one frame's markers tell no more about them than their limits: "
            f"too few markers beyond them, or too close): {names}; what their motion would reveal is left to the priors"
            + ("/couplings" if model.config.couplings else "")
        )
    table = model.joint_table
    for n, (name, span, blind) in enumerate(zip(table.names, ranges, undetermined)):
        if blind:
            continue
        if table.prismatic[n]:
            limits = table.span[n]
            least = 0.1 * (limits if np.isfinite(limits) else model.size_m)
            if span < least:
                warnings.append(
                    f"joint '{name}' moves only {1000 * span:.1f} mm beyond its pose noise over the frames used (< {1000 * least:.1f} mm): "
                    "what its motion would reveal is left to the priors; record a wider motion or more frames"
                )
        elif span < min_range_rad:
            warnings.append(
                f"joint '{name}' moves only {np.degrees(span):.1f} deg beyond its pose noise over the frames used "
                f"(< {np.degrees(min_range_rad):.0f} deg): "
                "what its motion would reveal is left to the priors; record a wider motion or more frames"
            )
    return warnings
