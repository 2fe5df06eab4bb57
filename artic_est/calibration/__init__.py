"""Stage 1, calibration: the subject's base pose, segment lengths and marker offsets, jointly with every frame's pose.

Unknowns: the free parameters p (prior std > 0; std 0 holds a parameter) and one pose per frame,
a tangent increment v_i (nv,) around a seed (q_i = seed_i ⊕ v_i, `pin.integrate`). The cost is
the MAP one,

    1/2 Σ_i Σ_seen m  ρ(|h_m(p, q_i) - y_im|² / σ_m²)  +  1/2 Σ_i Σ_c ((q_i[j_c] - a_c q_i[f_c]) / s_c)²
        +  1/2 Σ_k ((p_k - p0_k) / std_k)²,

with ρ(s) = s (least squares) or a robust ρ on each marker's 3-vector residual (Huber, soft-L1,
or the redescending Cauchy ρ(s) = log(1 + s)); the middle term is the config's soft couplings
(`couplings: [{joint, follows, ratio, std}]`, the same rows the filter applies), a prior on every
frame's pose; bounds are the segments' `min`/`max`; poses stay inside the joint limits (a bounded
joint is evaluated clipped to its limits). Frames with missing markers count for the markers they
see. The per-frame pose fits (IK seeds, refinements, refits: `poses.py`) minimise the same pose
terms.

Solver: `scipy.optimize.least_squares` ('trf', its sparse LSMR trust-region solver) with the
analytic Jacobian in sparse form, in whitened variables and short passes (`problem`, `solve`);
robust losses by iteratively reweighted least squares; the posterior by the Schur complement over
the poses (`posterior`).

Modules, each importing only those listed before it:

    poses.py        many frames' poses at once: IK seeds, refinements, refits (couplings included)
    identifiability.py  what the markers cannot tell: the directions left to the priors, told_part, on_conventions
    result.py       CalibrationResult and its summary; calibrated_model
    inputs.py       the marker array and the frames asked for, checked; the frames' IK seeds
    base_prior.py   a fixed base's prior re-centred where the markers put it
    problem.py      the MAP problem: residuals, Jacobian blocks, whitened variables
    solve.py        the solve in passes, robust weights, refits from random starts, conventions kept
    posterior.py    the parameters' posterior, bound and prior-decided flags
    diagnostics.py  marker noise, the residuals' noise level, joint motion, undetermined joints
    joint_solve.py  calibrate(), step by step
    recording_passes.py  the whole-recording fit's filter passes (in lockstep) and their whitening
    recording.py    the whole-recording fit (the filter's likelihood, Gauss-Newton in stages); calibrate_recording
    refine.py       that fit on a recording to track, its prior a calibration's posterior
    subjects.py     simulated subjects off the config (what a calibration should find)
"""

from __future__ import annotations

from .base_prior import _base_prior_from_data as _base_prior_from_data
from .inputs import _check_markers as _check_markers
from .joint_solve import DEFAULT_MIN_RANGE_RAD, calibrate
from .result import NOISE_FLOOR, CalibrationResult, calibrated_model
from .solve import ROBUST_LOSSES

__all__ = ["DEFAULT_MIN_RANGE_RAD", "NOISE_FLOOR", "ROBUST_LOSSES", "CalibrationResult", "calibrate", "calibrated_model"]
