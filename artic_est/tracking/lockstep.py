"""Held-marker filter passes at many parameter vectors over one recording, stepped together (`kernels.lockstep`).

A held pass (`fit_recording`'s: only the held markers, nothing gated) at one p differs from the
same pass at another only in its numbers: the same frames restart the track, update and predict.
So B of them step together, two compiled calls per frame for all B (the prediction; the
kinematics and update) and one Pinocchio call per filter, instead of B filters' Python per step
(most of a small model's pass: the index finger's passes are ~4x faster in a batch of 27, ~1.7x
alone). Each filter's numbers are `JerkEKF`'s to the bit.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..body.model import MarkerModel
from ..errors import TrackingError
from ..kernels.lockstep import predict_all, update_all
from .ekf import JerkEKF

Array = npt.NDArray[np.float64]


class Lockstep:
    """Held passes of up to `size` filters on private copies of a model (its parameters set per run)."""

    def __init__(self, model: MarkerModel, size: int) -> None:
        self.models = [model.with_params(model.p) for _ in range(size)]

    def run(self, ps: list[Array], times: Array, markers: Array, psds: Array | None = None, **options) -> tuple[Array, Array]:
        """The filter with nothing gated (`gate_probability` 1) at each p of ps (at most `size`) over frames (T, M, 3) [m] at
        times (T,) [s], NaN = missing, each with its jerk spectral densities psds (B, nv) (default the options'): its
        predicted markers (B, T, M, 3) [m] (NaN where it did not update) and the log-likelihood of its markers (B,)
        (`JerkEKF.log_likelihood`)."""
        if len(ps) > len(self.models):
            raise ValueError(f"{len(ps)} parameter vectors for a lockstep of {len(self.models)} filters")
        if psds is not None and len(psds) != len(ps):
            raise ValueError(f"{len(psds)} rows of jerk densities for {len(ps)} parameter vectors")
        models = self.models[: len(ps)]
        for m, p in zip(models, ps):
            m.set_params(p)
        own = [{}] * len(ps) if psds is None else [{"jerk_psd": psd} for psd in psds]
        filters = [JerkEKF(m, **{**options, **mine, "gate_probability": 1.0}) for m, mine in zip(models, own)]
        first, model = filters[0], models[0]
        b_count, nv, n_markers = len(ps), model.nv, model.n_markers
        q = np.empty((b_count, model.nq))
        va, cov = np.zeros((b_count, 2 * nv)), np.zeros((b_count, 3 * nv, 3 * nv))
        q_std, dq = np.empty((b_count, nv)), np.empty((b_count, nv))
        for b, f in enumerate(filters):
            f.va = va[b]  # a restart zeroes it in place, a limit stops it in place
        positions, jac = np.empty((b_count, n_markers, 3)), np.empty((b_count, n_markers, 3, nv))
        used, gated = np.empty((b_count, n_markers), np.bool_), np.empty((b_count, n_markers), np.bool_)
        n_used, log_likelihood = np.zeros(b_count, np.int64), np.zeros(b_count)
        placements = np.empty((b_count,) + model._placements.shape)  # each filter's joint placements and Jacobian, copied per frame
        jacobians = np.empty((b_count,) + model._jacobian.shape)
        kinematics = (
            placements, jacobians, model.layout.marker_joint, np.stack([m._marker_local for m in models]), model.layout.support,
            np.stack([m._rot_base for m in models]), np.stack([m._trans_base for m in models]), positions, jac,
        )
        coupling = first._coupling
        coupling_residual = np.zeros((b_count, len(coupling)))
        euclidean, limits = first._euclidean, first._limits
        predicting: tuple = (np.stack([f.psd for f in filters]), first._max_variance, q_std, dq, euclidean, *limits)
        updating: tuple = (first.variance, first.gate, coupling, coupling_residual, first._coupling_variance, dq, used, gated, q_std,
                    n_used, log_likelihood, q, euclidean, *limits)  # fmt: skip
        # each filter's kinematics at its q: Pinocchio's pass, read in place (or, if its layout differs, the model's copy)
        passes = [m.kinematics if m._placements_copied else partial(pin.computeJointJacobians, m.pin_model, m.data) for m in models]
        sources = [(m._placements, m._jacobian) for m in models]
        reacquire, lost_frames = first.reacquire_after_s, first.lost_frames
        lost_after_update = lost_frames if first.marker_lost_s < 0.0 else 0  # nothing gated: `step`'s count after an update
        predicted = np.full((b_count, len(times), n_markers, 3), np.nan)
        time, last_update, bad_frames = None, 0.0, 0
        for k, (t, frame) in enumerate(zip(times, markers)):
            if time is None or t - last_update > reacquire or bad_frames >= lost_frames:  # `JerkEKF.step`'s restart
                if np.isinf(frame).any():
                    raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
                if np.isnan(frame).any(axis=1).all():
                    continue  # nothing to start from: the filter stays as it was
                for b, f in enumerate(filters):
                    if time is not None:
                        f.q, f.time = q[b].copy(), time
                    f._restart(t, frame)
                    q[b], cov[b] = f.q, f.cov
                time, last_update, bad_frames = t, t, 0
                continue
            if t < time:
                raise TrackingError(f"time goes backwards: {t} s after {time} s; give frames in time order")
            if t > time:
                predict_all(q, va, cov, t - time, *predicting)
                if not euclidean:
                    for b, f in enumerate(filters):
                        q[b] = f._advance(q[b], dq[b])
                time = t
            for b, (kinematics_pass, (placement, jacobian)) in enumerate(zip(passes, sources)):
                kinematics_pass(q[b])
                placements[b], jacobians[b] = placement, jacobian
            if len(coupling):
                for b, m in enumerate(models):
                    coupling_residual[b] = -(coupling @ m.difference(first._zero, q[b]))
            if not update_all(*kinematics, cov, va, frame, *updating):
                raise TrackingError(f"frame at t={t} s contains inf; write NaN for a missing marker")
            if n_used[0]:
                if not euclidean:
                    for b, f in enumerate(filters):
                        q[b] = f._advance(q[b], dq[b])
                last_update = t
                bad_frames = lost_after_update
            else:
                bad_frames = 0
            predicted[:, k] = positions
        return predicted, log_likelihood
