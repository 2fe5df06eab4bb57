"""The filter passes of a whole-recording fit (`recording.fit_recording`) and the whitening of their innovations.

`_run` is the jerk-model filter over a recording keeping each frame's predicted markers (and, asked,
what whitens its innovations: `_Whitening`); `_Passes` runs it at parameters p, and the held-marker
passes of many p together (`Lockstep`), forked over processes for a batch.
"""

from __future__ import annotations

import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..tracking.ekf import LOG_2PI, JerkEKF
from ..tracking.lockstep import Lockstep

Array = npt.NDArray[np.float64]


class _InnovationEKF(JerkEKF):
    """A JerkEKF that keeps each frame's predicted marker positions (and, asked, what whitens its innovation).

    Its `likelihood` counts a gated marker as one at the gate, so that it changes continuously as
    a marker crosses the gate: the filter's own `log_likelihood` leaves a gated marker out, a jump
    of several nats there, which a fit over p would chase.
    """

    def __init__(self, model: MarkerModel, n_frames: int, keep_whitening: bool, **options) -> None:
        super().__init__(model, **options)
        self.frame = -1
        self.gated_term = 0.0  # the gated markers' log-density at the gate, summed
        self.predicted = np.full((n_frames, model.n_markers, 3), np.nan)
        self.keep_whitening = keep_whitening
        if keep_whitening:
            self.p_qq = np.zeros((n_frames, self.nv, self.nv))
            self.jacobians = np.zeros((n_frames, model.n_markers, 3, self.nv))
            self.used = np.zeros((n_frames, model.n_markers), dtype=bool)

    def _measure(self, t: float, frame: Array) -> tuple:
        if self.keep_whitening:
            self.p_qq[self.frame] = self.cov[: self.nv, : self.nv]  # before the update changes it
        out = super()._measure(t, frame)
        gated = out[1]
        if gated.any():
            self.gated_term -= 0.5 * float(np.sum(self.gate + 3.0 * LOG_2PI + 3.0 * np.log(self.variance[gated])))
        positions, jac = self._predicted
        self.predicted[self.frame] = positions
        if self.keep_whitening:
            self.jacobians[self.frame] = jac
            self.used[self.frame] = out[0]
        return out

    @property
    def likelihood(self) -> float:
        """The log-likelihood of the markers so far, a gated marker as one at the gate [-]."""
        return self.log_likelihood + self.gated_term


def _run(model: MarkerModel, times: Array, markers: Array, keep_whitening: bool, **options) -> _InnovationEKF:
    ekf = _InnovationEKF(model, len(times), keep_whitening, **options)
    for k, (t, frame) in enumerate(zip(times, markers)):
        ekf.frame = k
        ekf.step(t, frame)
    return ekf


class _Whitening:
    """Each updated frame's innovation y - h(q_pred) on its used markers, whitened by its S = H P H' + R (as the base run had them).

    The frames are grouped by how many markers they used, each group's algebra batched; `residuals` keeps the frames' order.
    """

    def __init__(self, run: _InnovationEKF, markers: Array) -> None:
        frames = np.flatnonzero(run.used.any(axis=1) & ~np.isnan(run.predicted[:, 0, 0]))
        counts = run.used[frames].sum(axis=1)
        starts = np.concatenate([[0], np.cumsum(3 * counts)])  # each frame's first row in the residuals
        self.size = int(starts[-1])
        self.groups = []  # (their (frame, marker) cells (n, u), measured (n, 3u), rows (n, 3u), inverse roots (n, 3u, 3u))
        for u in np.unique(counts):
            mine = np.flatnonzero(counts == u)
            k = frames[mine]
            used = np.nonzero(run.used[k])[1].reshape(len(k), u)  # row-major: each frame's markers in order
            h = run.jacobians[k[:, None], used].reshape(len(k), 3 * u, run.nv)
            s = h @ run.p_qq[k] @ h.transpose(0, 2, 1) + np.eye(3 * u) * np.repeat(run.variance[used], 3, axis=1)[:, None, :]
            rows = starts[mine, None] + np.arange(3 * u)
            cells = k[:, None] * markers.shape[1] + used
            measured = markers.reshape(-1, 3)[cells].reshape(len(k), 3 * u)
            self.groups.append((cells, measured, rows, np.linalg.inv(np.linalg.cholesky(s))))

    def residuals(self, predicted: Array) -> Array:
        """Whitened innovations (n_e,) of a run's predicted positions (T, M, 3) (0 where a run lost a frame)."""
        out = np.empty(self.size)
        for cells, measured, rows, roots in self.groups:
            nu = measured - np.take(predicted.reshape(-1, 3), cells, axis=0).reshape(measured.shape)
            out[rows] = (roots @ np.where(np.isnan(nu), 0.0, nu)[..., None])[..., 0]
        return out


class _Passes:
    """Filter passes over (the first frames of) one recording at parameters p; held passes at many p stepped together
    (`Lockstep`), forked into `workers` processes for a batch."""

    def __init__(self, model: MarkerModel, times: Array, markers: Array, workers: int, batch: int, options: dict) -> None:
        self.model = model.with_params(model.p)  # a private copy: set_params never reaches the caller
        self.times, self.markers, self.options = times, markers, options
        self.count = 0
        self.pool = None
        # Fork only from the main thread of a process allowed children: a daemonic process (a multiprocessing pool's,
        # a dask worker's) may not have any, and a fork from another thread copies that thread alone (_FORKED is per process).
        forkable = threading.current_thread() is threading.main_thread() and not multiprocessing.current_process().daemon
        self.workers = workers if workers > 1 and forkable and "fork" in multiprocessing.get_all_start_methods() else 1
        self.lockstep = Lockstep(model, -(-batch // self.workers))  # the largest share of a batch
        if self.workers > 1:  # its workers fork at its first batch, each a copy of this object as it was then
            self.pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("fork"))

    def set_psd(self, psd: Array) -> None:
        """Run every later pass with the jerk spectral densities psd (nv,) (the forked workers get them with each batch)."""
        self.options = {**self.options, "jerk_psd": psd}

    def run(self, p: Array, frames: int, held: npt.NDArray[np.bool_] | None = None, keep_whitening: bool = True) -> _InnovationEKF:
        """The filter over the first `frames` frames at p; `held` (frames, M): only those markers, none gated (smooth in p)."""
        self.count += 1
        self.model.set_params(p)
        if held is None:
            chosen, options = self.markers[:frames], self.options
        else:
            chosen, options = self._chosen(frames, held), {**self.options, "gate_probability": 1.0}  # nothing gated
        return _run(self.model, self.times[:frames], chosen, keep_whitening, **options)

    def held(
        self, ps: list[Array], frames: int, held: npt.NDArray[np.bool_], psds: Array | None = None
    ) -> tuple[list[Array], Array]:
        """The predicted markers (frames, M, 3) and the log-likelihood of the held-marker pass at each p (B,), each with its
        jerk spectral densities psds (B, nv) (default the options'), in parallel where forked."""
        self.count += len(ps)
        if psds is None and "jerk_psd" in self.options:  # explicit: a worker holds the options it forked with
            psds = np.tile(self.options["jerk_psd"], (len(ps), 1))
        shares = [list(share) for share in np.array_split(np.arange(len(ps)), min(self.workers, len(ps)))]
        if self.pool is None or len(shares) == 1:
            out = [self._held(ps, frames, held, psds)]
        else:
            global _FORKED
            _FORKED = self  # what the workers inherit if this batch forks them
            batches = [[ps[i] for i in share] for share in shares]
            mine = [None if psds is None else psds[share] for share in shares]
            out = list(self.pool.map(_forked_held, batches, [frames] * len(shares), [held] * len(shares), mine))
        return [predicted for share in out for predicted in share[0]], np.concatenate([share[1] for share in out])

    def _held(self, ps: list[Array], frames: int, held: npt.NDArray[np.bool_], psds: Array | None = None) -> tuple[Array, Array]:
        return self.lockstep.run(ps, self.times[:frames], self._chosen(frames, held), psds, **self.options)

    def _chosen(self, frames: int, held: npt.NDArray[np.bool_]) -> Array:
        return np.where(held[..., None], self.markers[:frames], np.nan)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


_FORKED: _Passes | None = None


def _forked_held(ps: list[Array], frames: int, held: npt.NDArray[np.bool_], psds: Array | None) -> tuple[Array, Array]:
    assert _FORKED is not None
    return _FORKED._held(ps, frames, held, psds)
