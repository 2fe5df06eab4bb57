"""Simulated subjects off the config: the parameters a calibration should find, for benchmarks, tests and users' own checks."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from .identifiability import told_part


def perturbed_subject(
    model: MarkerModel, rng: np.random.Generator, offset_std_m: float = 0.004, told_only: bool = False
) -> npt.NDArray[np.float64]:
    """A subject's parameters (P,): lengths 10-20 % off the config (random sign), offsets ~4 mm, a fixed base ~5 mm / ~3 deg.

    Args:
        model: The config's model; its `p` is the config.
        rng: The subject's random draws (lengths' signs and sizes, offsets, base), in that order.
        offset_std_m: Std of each marker offset's change [m].
        told_only: Keep only what markers can tell (`identifiability.told_part`): along the other
            directions a subject differs from the config by a convention (other zero angles), which no
            calibration can know.

    Returns:
        The parameters, within the config's bounds.
    """
    prm = model.params
    delta = np.zeros(len(model.p))
    n_seg = prm.segments.stop - prm.segments.start
    delta[prm.segments] = model.p[prm.segments] * rng.choice([-1, 1], n_seg) * rng.uniform(0.1, 0.2, n_seg)
    delta[prm.offsets] = rng.normal(0.0, offset_std_m, prm.offsets.stop - prm.offsets.start)
    if prm.base.stop > prm.base.start:  # a fixed base; a floating one is tracked, not calibrated
        delta[prm.base] = np.r_[rng.normal(0.0, 0.005, 3), rng.normal(0.0, 0.05, 3)]
    if told_only:
        delta = told_part(model, delta)
    return np.clip(model.p + delta, prm.lower, prm.upper)
