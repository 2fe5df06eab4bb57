"""Tracking a whole recording: the filter over every frame, optional output grid, optional smoothing."""

from __future__ import annotations

import sys
import time as wallclock
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..body.model import MarkerModel
from ..errors import TrackingError
from ..kernels import predict_state
from ..sources.base import MarkerData
from .ekf import Estimate, JerkEKF, max_variances
from .parameter_ekf import ParameterEKF
from .smoother import Smoothed, fall_back_to_filter, rts_smooth, segment_bounds

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Track:
    """Estimates over a recording, one row per output time.

    Attributes:
        time: (K,) [s].
        q: (K, nq) configurations.
        qd, qdd: (K, nv) tangent velocity and acceleration.
        q_std: (K, nv) std of q per tangent coordinate.
        nis: (K,) normalised innovation squared (0 where no update).
        dof: (K,) its degrees of freedom.
        used, gated: (K, M) markers used / rejected by the gate.
        q_cov: (K, nv, nv) covariance of q (tangent space).
        us_per_frame: Mean filter time per marker frame [µs] (predictions and update).
        log_likelihood: The filter's log-likelihood of the run (`JerkEKF.log_likelihood`: the used
            markers' innovations, summed over its updates) [-]; NaN for a smoothed track.
        model: The model the estimates were made with (`track_recording(refine=True)`: the refined
            one), whose parameters place the model's markers (`marker_results`); None when not known
            (a Track built from arrays, or from a live source, whose refined parameters move).
    """

    time: Array
    q: Array
    qd: Array
    qdd: Array
    q_std: Array
    nis: Array
    dof: npt.NDArray[np.int64]
    used: npt.NDArray[np.bool_]
    gated: npt.NDArray[np.bool_]
    q_cov: Array
    us_per_frame: float = float("nan")
    log_likelihood: float = float("nan")
    model: MarkerModel | None = None

    def __len__(self) -> int:
        return len(self.time)

    @classmethod
    def from_estimates(
        cls, estimates: Sequence[Estimate], us_per_frame: float = float("nan"), log_likelihood: float = float("nan"),
        model: MarkerModel | None = None,
    ) -> Track:
        """Stack filter Estimates (their q covariance included), made with `model` (None: not known)."""
        if not estimates:
            raise TrackingError("no estimates: the recording has no frame")
        return cls(
            time=np.array([e.time for e in estimates]),
            q=np.array([e.q for e in estimates]),
            qd=np.array([e.qd for e in estimates]),
            qdd=np.array([e.qdd for e in estimates]),
            q_std=np.array([e.q_std for e in estimates]),
            nis=np.array([e.nis for e in estimates]),
            dof=np.array([e.dof for e in estimates]),
            used=np.array([e.used for e in estimates]),
            gated=np.array([e.gated for e in estimates]),
            q_cov=np.array([e.q_cov for e in estimates]),
            us_per_frame=us_per_frame,
            log_likelihood=log_likelihood,
            model=model,
        )


REFINE_SECONDS = 60.0  # of a recording, what `refine` learns the parameters from (they are constant)


def refines_by_default(model: MarkerModel) -> bool:
    """True for a model calibrated by the joint solve on N frames (a calibrated YAML whose `calibration.recording_frames`
    is 0 or absent, with a covariance): `artic-est track` refines such a model on the recording it tracks.

    That solve keeps a bias of order σ² (errors in variables) that its covariance does not carry; refined on the
    tracked recording (`track_recording(refine=True)`), a 20-frame calibration tracks like the true model
    (README, "The calibration's uncertainty in the filter"). A whole-recording calibration is consistent already.
    """
    calibration = model.config.calibration
    return model.param_covariance is not None and calibration is not None and not calibration.get("recording_frames")


def chosen_refine(model: MarkerModel, refine: bool | None) -> tuple[bool, str | None]:
    """`track`'s --refine / --no-refine (None: `refines_by_default`) and, when the default turned it on, the line that says so."""
    if refine is not None:
        return refine, None
    if not refines_by_default(model):
        return False, None
    return True, (f"refining the model on this recording (its first {REFINE_SECONDS:g} s): it was calibrated from a few frames "
                  "by the joint solve (--no-refine: track it as calibrated)")


def make_filter(model: MarkerModel, record: bool = False, consider: bool = False, refine: bool = False, **options) -> JerkEKF:
    """The filter for a model: `ParameterEKF` to carry (consider) or refine its parameters' uncertainty, else `JerkEKF`.

    Args:
        consider: Carry the model's parameter covariance (`param_covariance`, the calibration's)
            into the filter: gates, gains and q_std account for it.
        refine: Also estimate the parameters online.
        **options: As `JerkEKF`.
    """
    if consider or refine:
        return ParameterEKF(model, refine=refine, **options)
    return JerkEKF(model, record=record, **options)


MAX_TRACK_BYTES = 4 * 2**30  # a track larger than this in memory is refused before any work


def check_output_rate(model: MarkerModel, span_s: float, output_hz: float, what: str = "output_hz") -> None:
    """Refuse an output grid whose track (q, qd, qdd, q_std, q_cov, markers used per row) would not fit in memory.

    Args:
        what: The rate's name in the message (a command line passes its flag, e.g. "--output-hz").

    Raises:
        TrackingError: naming the rows, the bytes and the highest rate that fits.
    """
    if not output_hz > 0:
        raise TrackingError(f"{what}: {output_hz} is not a positive rate in Hz")
    row_bytes = 8 * (model.nq + 3 * model.nv + model.nv**2 + 3) + 2 * model.n_markers
    rows = span_s * output_hz + 1
    if rows * row_bytes > MAX_TRACK_BYTES:
        most = (MAX_TRACK_BYTES / row_bytes - 1) / max(span_s, 1e-9)
        raise TrackingError(
            f"{what}: {output_hz:g} Hz over {span_s:.3g} s is {rows:.3g} rows, about {rows * row_bytes / 2**30:.3g} GiB; "
            f"give a rate of at most {most:.3g} Hz"
        )


def output_times(model: MarkerModel, times: Array, output_hz: float) -> Array:
    """A regular grid at output_hz [Hz] spanning the recording's times [s], its track checked to fit in memory."""
    span = float(times[-1] - times[0])
    check_output_rate(model, span, output_hz)
    n = int(np.floor(span * output_hz + 1e-9)) + 1
    return times[0] + np.arange(n) / output_hz


def filter_recording(
    model: MarkerModel,
    data: MarkerData,
    output_hz: float | None = None,
    record: bool = False,
    progress: Callable[[int, int], None] | None = None,
    on_estimate: Callable[[Estimate, np.ndarray], None] | None = None,
    consider: bool = False,
    **ekf_options,
) -> tuple[Track, JerkEKF]:
    """Run the JerkEKF (`consider`: the ParameterEKF carrying the model's parameter covariance) over every frame of `data`.

    The markers of `data` are in model order. Rows are the frames, or with output_hz a regular grid
    (the filter predicts to each grid time between frames, as a controller reading it at that rate
    would see it). `on_estimate(estimate, frame)` is called after each frame's update (e.g. a live
    display); it must return quickly.

    Returns:
        (the Track, its `log_likelihood` the filter's; the filter, whose `history` the smoother
        takes when `record`).
    """
    if data.markers.shape[1] != model.n_markers:
        raise TrackingError(f"markers have {data.markers.shape[1]} columns, the model {model.n_markers}; match them by label first")
    if len(data) == 0:
        raise TrackingError("the recording has no frame")
    ekf = make_filter(model, record=record, consider=consider, **ekf_options)
    grid = None if output_hz is None else output_times(model, data.times, output_hz)
    rows: list[Estimate] = []
    g = 0
    ekf.warm_up()  # the kernels' first load is not the filter's time per frame
    start = wallclock.perf_counter()
    for k, (t, frame) in enumerate(data):
        if grid is not None:
            while g < len(grid) and grid[g] < t:
                if ekf.initialized:
                    rows.append(ekf.predict(grid[g]))
                g += 1
            estimate = ekf.step(t, frame)
            if g < len(grid) and grid[g] == t:
                rows.append(estimate)
                g += 1
        else:
            estimate = ekf.step(t, frame)
            rows.append(estimate)
        if on_estimate is not None:
            on_estimate(estimate, frame)
        if progress is not None and k % 1000 == 0:
            progress(k, len(data))
    elapsed = wallclock.perf_counter() - start
    if progress is not None:
        progress(len(data), len(data))
    return Track.from_estimates(rows, 1e6 * elapsed / len(data), ekf.log_likelihood, model), ekf


def filter_source(
    model: MarkerModel,
    source: Iterable[tuple[float, np.ndarray]],
    on_estimate: Callable[[Estimate, np.ndarray], None] | None = None,
    ekf: JerkEKF | None = None,
) -> tuple[Track, JerkEKF]:
    """Run the JerkEKF over a live MarkerSource (e.g. sources.udp.UdpSource) until it ends.

    One row per frame. `on_estimate(estimate, frame)` is called right after each update (publish,
    display; `estimate.q_cov` is the q covariance); pass your own `ekf` to step one you built (e.g.
    a labelling filter's). Raises TrackingError if no frame came.
    """
    ekf = JerkEKF(model) if ekf is None else ekf
    rows: list[Estimate] = []
    clock = wallclock.perf_counter
    elapsed = 0.0  # in the filter and on_estimate, not waiting for frames
    for t, frame in source:
        start = clock()
        estimate = ekf.step(t, frame)
        if on_estimate is not None:
            on_estimate(estimate, frame)
        elapsed += clock() - start
        rows.append(estimate)
    if not rows:
        raise TrackingError("no marker frame arrived; check the sender's address and that it is running")
    return Track.from_estimates(rows, 1e6 * elapsed / len(rows), ekf.log_likelihood), ekf


def smoothed_track(model: MarkerModel, smoothed: Smoothed, filtered: Track, output_hz: float | None = None) -> Track:
    """The smoother's states as a Track: at the update times, or propagated to an output grid."""
    nv = model.nv
    time, q, va, cov = smoothed.time, smoothed.q, np.hstack([smoothed.qd, smoothed.qdd]), smoothed.cov
    if output_hz is not None:
        grid = output_times(model, time, output_hz)
        index = np.clip(np.searchsorted(time, grid, side="right") - 1, 0, len(time) - 1)
        rows_q, rows_va, rows_std, rows_cov = [], [], [], []
        cap = max_variances(model)
        for t, k in zip(grid, index):
            state, p, std = va[k].copy(), cov[k].copy(), np.empty(nv)
            dq = predict_state(state, p, max(t - time[k], 0.0), model.jerk_psd, cap, std)
            rows_q.append(model.integrate(q[k], dq))
            rows_va.append(state)
            rows_std.append(std)
            rows_cov.append(p[:nv, :nv])
        time, q, va, q_std, q_cov = grid, np.array(rows_q), np.array(rows_va), np.array(rows_std), np.array(rows_cov)
        used = np.zeros((len(grid), model.n_markers), bool)
        gated = used.copy()
        nis, dof = np.zeros(len(grid)), np.zeros(len(grid), dtype=np.int64)
    else:
        q_std, q_cov = smoothed.q_std, cov[:, :nv, :nv]
        rows = np.searchsorted(filtered.time, time)
        used, gated, nis, dof = filtered.used[rows], filtered.gated[rows], filtered.nis[rows], filtered.dof[rows]
    return Track(time, q, va[:, :nv], va[:, nv:], q_std, nis, dof, used, gated, q_cov, filtered.us_per_frame, model=model)


def track_recording(
    model: MarkerModel,
    data: MarkerData,
    output_hz: float | None = None,
    smooth: bool = False,
    progress: Callable[[int, int], None] | None = None,
    on_estimate: Callable[[Estimate, np.ndarray], None] | None = None,
    refine: bool = False,
    consider: bool | None = None,
    **ekf_options,
) -> tuple[Track, Track | None]:
    """Filter a recording (and smooth it): returns (filtered, smoothed or None), each carrying the model it was tracked with.

    With smoothing the filtered track has one row per frame and output_hz applies to the smoothed
    one. `on_estimate(estimate, frame)` is called after each frame's filter update.

    Args:
        refine: First refine the model's parameters on the recording
            (`calibration.refine.refine_on_recording` over its first `REFINE_SECONDS`, the prior
            the model's calibration posterior), then track with them, carrying their posterior:
            the tracks' `model` is the refined model (its markers are where the results put them).
        consider: Carry the parameters' covariance (the model's `param_covariance`, e.g. from a
            calibrated YAML) into the filter (default: whenever the model has one, and with
            `refine`). The smoother runs on the plain filter (its σ then leaves the parameters'
            uncertainty out).
    """
    if refine:
        from ..calibration.refine import refine_on_recording  # a calibration on the recording first: the layer above, loaded when asked for

        head = data.head(REFINE_SECONDS)
        model = refine_on_recording(model, head.times, head.markers, **ekf_options)
    consider = (refine or model.param_covariance is not None) if consider is None else consider
    filtered, ekf = filter_recording(
        model, data, None if smooth else output_hz, record=smooth, progress=progress, on_estimate=on_estimate,
        consider=consider and not smooth, **ekf_options,
    )
    if not smooth:
        return filtered, None
    assert ekf.history is not None  # record=smooth
    smoothed = fall_back_to_filter(model, rts_smooth(model, ekf.history), ekf.history, data.times, data.markers)
    if smoothed.kept_filtered:
        print(f"warning: smoothing: {smoothed.kept_filtered} of {len(segment_bounds(ekf.history))} track segments kept as filtered "
              "(smoothed, they fitted the markers worse than the filter)", file=sys.stderr)
    if smoothed.kept_joints:
        joints = ", ".join(f"{name} ({n})" for name, n in smoothed.kept_joints.items())
        print(f"notice: smoothing: joints the markers leave to the prior kept as filtered (in so many of "
              f"{len(segment_bounds(ekf.history))} segments): {joints}", file=sys.stderr)
    return filtered, smoothed_track(model, smoothed, filtered, output_hz)


def with_jerk_scale(model: MarkerModel, scale: float) -> MarkerModel:
    """The model with every jerk spectral density multiplied by `scale`."""
    psd = {key: value * scale for key, value in model.config.jerk_psd.items()}
    return model.with_params(model.p, jerk_psd=psd)


def tune_jerk_psd(
    model: MarkerModel, data: MarkerData, low: float = 1e-3, high: float = 1e3, iterations: int = 14
) -> tuple[MarkerModel, float]:
    """Scale the jerk spectral densities to the motion in `data` by maximum likelihood.

    The likelihood is the filter's own (Gaussian innovations of the used markers); a golden-section
    search over log10(scale) in [low, high] finds its maximum. Returns the tuned model and the scale.
    """
    if len(data) == 0:
        raise TrackingError("the recording has no frame to tune the jerk model on")
    golden = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = np.log10(low), np.log10(high)

    def likelihood(log_scale: float) -> float:  # `filter_recording`'s, without the track
        ekf = JerkEKF(model, jerk_psd=model.jerk_psd * 10.0**log_scale)
        for t, frame in data:
            ekf.step(t, frame)
        return ekf.log_likelihood

    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = likelihood(c), likelihood(d)
    for _ in range(iterations):
        if fc > fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = likelihood(c)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = likelihood(d)
    scale = 10.0 ** (c if fc > fd else d)
    return with_jerk_scale(model, scale), scale


def tracking_errors(model: MarkerModel, track: Track, truth_time: Array, truth_q: Array) -> Array:
    """Tangent-space error (K, nv) of the track against a truth sampled at truth_time [s].

    The truth is interpolated on the manifold to each track time (clamped at the ends).
    """
    after = np.clip(np.searchsorted(truth_time, track.time), 1, len(truth_time) - 1)
    before = after - 1
    span = truth_time[after] - truth_time[before]
    alpha = np.clip((track.time - truth_time[before]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    errors = np.empty((len(track), model.nv))
    for k, (i, j, a, q) in enumerate(zip(before, after, alpha, track.q)):
        true_q = model.integrate(truth_q[i], a * model.difference(truth_q[i], truth_q[j]))
        errors[k] = model.difference(true_q, q)
    return errors
