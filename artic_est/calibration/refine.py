"""The model refined on the recording it is to track: the whole-recording fit, its prior the calibration's posterior."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from .identifiability import prior_root
from .recording import MAX_RESTARTS, fit_recording, recording_information


def refine_on_recording(model: MarkerModel, times: npt.ArrayLike, markers: npt.ArrayLike, progress=None, **options) -> MarkerModel:
    """The model with its parameters refined on a recording it is to track: `fit_recording` from its calibration.

    The prior is the model's calibration posterior (`param_covariance`, held along the directions
    the calibration left to the priors, so the conventions stay; without one, the config's priors)
    about its values; the recording's data information at the filter's poses picks the
    directions. The returned model carries p at the maximum and the posterior covariance
    R (I + R' I R)^-1 R' (`prior_root`), the information I taken there: what the filter's
    consider term needs. The consistent way to learn p from the tracked recording itself (after a
    short calibration the lengths, offsets and base are what limit tracking, not the filter). The
    start is far (a few frames' calibration): the fit climbs again while it still gains (`MAX_RESTARTS`).

    Args:
        model: The (calibrated) model, its jerk model tuned to the recording.
        times: Frame times (T,) [s], increasing.
        markers: Frames (T, M, 3) [m] in the model's marker order, NaN = missing.
        **options: As `JerkEKF`.
    """
    times, markers = np.asarray(times, dtype=float), np.asarray(markers, dtype=float)
    covariance = model.param_covariance

    start_information, _ = recording_information(model, model.p, times, markers, **options)
    fit = fit_recording(model, times, markers, start_information, progress=progress, covariance=covariance, restarts=MAX_RESTARTS,
                        **options)
    root = prior_root(model, covariance)
    information, _ = recording_information(model, fit.params, times, markers, **options)
    posterior = root @ np.linalg.inv(np.eye(root.shape[1]) + root.T @ information @ root) @ root.T
    return model.with_params(fit.params, covariance=0.5 * (posterior + posterior.T))
