"""Stage 2, tracking: the jerk-model EKF, its smoother and labeller, and whole recordings through them.

Modules, each importing only those listed before it (and `body/`, `kernels/`, `sources/base`):

    ekf.py            JerkEKF: state [q, qd, qdd], predict to any time, gated update, restarts; Estimate
    parameter_ekf.py  ParameterEKF: the model's parameters in the state (consider / refine)
    smoother.py       the RTS smoother over a recorded filter, with its fall-back to the filter
    label_search.py   a labelling without a prediction (root placements, ICP, branches)
    labelling.py      unlabelled points labelled by the filter's prediction (min-cost assignment)
    recording.py      a whole recording: Track, filter, output grid, smoothing, jerk tuning, errors
    scoring.py        a track's RMSE and 2σ coverage against a truth

`track_recording(refine=True)` first refines the model on the recording
(`calibration.refine`): the one call up a layer, imported when asked for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .ekf import Estimate, JerkEKF
    from .labelling import LabellingFilter
    from .parameter_ekf import ParameterEKF
    from .recording import Track, filter_recording, track_recording, tracking_errors, tune_jerk_psd
    from .scoring import score_track
    from .smoother import Smoothed, rts_smooth

_LAZY = {  # public name -> the submodule that defines it
    "Estimate": "ekf",
    "JerkEKF": "ekf",
    "LabellingFilter": "labelling",
    "ParameterEKF": "parameter_ekf",
    "Track": "recording",
    "filter_recording": "recording",
    "track_recording": "recording",
    "tracking_errors": "recording",
    "tune_jerk_psd": "recording",
    "score_track": "scoring",
    "Smoothed": "smoother",
    "rts_smooth": "smoother",
}

__all__ = [
    "Estimate",
    "JerkEKF",
    "LabellingFilter",
    "ParameterEKF",
    "Smoothed",
    "Track",
    "filter_recording",
    "rts_smooth",
    "score_track",
    "track_recording",
    "tracking_errors",
    "tune_jerk_psd",
]


__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
