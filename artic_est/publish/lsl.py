"""Estimates published over Lab Streaming Layer (LSL): an outlet of one float64 sample per estimate.

`LslPublisher` (``--publish lsl://name=NAME``) is an outlet of one float64 sample per estimate, the
angle CSV's columns without ``time`` (`artic_est.files.angles.angle_columns`), each channel described by
``desc/channels/channel`` with ``label``, ``unit`` (rad, m or none) and ``type`` (JointAngle,
JointPosition, PositionX/Y/Z and OrientationA..D for a floating base's pose, Std, NIS, Count).
Each sample is stamped with its estimate's time (+ an offset), so a tracker reading from LSL
(`artic_est.sources.lsl`, whose module doc also says how to keep discovery on this machine)
publishes in the same clock.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ..errors import MarkerDataError
from ..sources.lsl import _import_pylsl, parse_lsl_url

if TYPE_CHECKING:  # only named in annotations: the model and the filter load Pinocchio
    from ..body.model import MarkerModel
    from ..tracking.ekf import Estimate


def _estimate_table(model: MarkerModel) -> tuple[list[str], list[str], list[str], dict[str, npt.NDArray[np.intp]]]:
    """Channel names, units and types of the angle CSV's columns without time, and where each comes from.

    Returns:
        names, units, types (one per channel) and index arrays: "q_cols"/"q" (a q coordinate),
        "angle_cols"/"angle" (arctan2(q[i + 1], q[i]) of a 2-coordinate joint), "std_cols"/"std"
        (a q_std coordinate); nis and markers_used are the last two channels.
    """
    t = model.joint_table
    names: list[str] = []
    units: list[str] = []
    types: list[str] = []
    index: dict[str, list[int]] = {key: [] for key in ("q_cols", "q", "angle_cols", "angle", "std_cols", "std")}

    def add(name: str, unit: str, kind: str, source: str, i: int) -> None:
        index[f"{source}_cols"].append(len(names))
        index[source].append(i)
        names.append(name)
        units.append(unit)
        types.append(kind)

    for n, name in enumerate(t.names):
        unit = t.units[n]
        prismatic = t.prismatic[n]
        add(name, unit, "JointPosition" if prismatic else "JointAngle", "angle" if t.continuous[n] else "q", int(t.q_index[n]))
        add(f"{name}_std", unit, "Std", "std", int(t.v_index[n]))
    if model.floating:
        from ..files.angles import BASE_POSE_COLUMNS, BASE_STD_COLUMNS

        pose_types = ("PositionX", "PositionY", "PositionZ", "OrientationB", "OrientationC", "OrientationD", "OrientationA")
        for i, (name, kind) in enumerate(zip(BASE_POSE_COLUMNS, pose_types)):
            add(name, "m" if i < 3 else "none", kind, "q", i)
        for i, name in enumerate(BASE_STD_COLUMNS):
            add(name, "m" if i < 3 else "rad", "Std", "std", i)
    names += ["nis", "markers_used"]
    units += ["none", "none"]
    types += ["NIS", "Count"]
    return names, units, types, {key: np.array(value, dtype=np.intp) for key, value in index.items()}


def estimate_channel_names(model: MarkerModel) -> list[str]:
    """The angle CSV's column names without time (`artic_est.files.angles.angle_columns`), as read from it."""
    from ..files.angles import angle_columns
    from ..tracking.recording import Track

    nv, m = model.nv, model.n_markers
    q = model.neutral()[None, :]
    one = Track(
        time=np.zeros(1), q=q, qd=np.zeros((1, nv)), qdd=np.zeros((1, nv)), q_std=np.zeros((1, nv)), nis=np.zeros(1),
        dof=np.zeros(1, dtype=np.int64), used=np.zeros((1, m), bool), gated=np.zeros((1, m), bool), q_cov=np.zeros((1, nv, nv)),
    )  # fmt: skip
    return [name for name in angle_columns(model, one) if name != "time"]


class LslPublisher:
    """An LSL outlet of one float64 sample per estimate: the angle CSV's columns (module doc).

    `send` fills a preallocated row and pushes it timestamped with the estimate's time (+
    `time_offset`); liblsl queues it for every consumer without blocking.

    Args:
        url: 'lsl://name=NAME'.
        model: The tracked model (the columns are its joints', as in the angle CSV).
        rate: Nominal rate [Hz] (the source's); 0 = irregular.
        time_offset: Added to each estimate's time [s]: 0 when the times are LSL's (an LslSource);
            e.g. pylsl.local_clock() - t0 for a source whose times start at t0. A timestamp of
            exactly 0 would mean "now" to liblsl.
        source_id: The stream's source_id; default 'artic-est-NAME'.

    Attributes:
        names: The channel labels (the CSV's columns without time).
        sent: Estimates pushed.
    """

    def __init__(self, url: str, model: MarkerModel, rate: float = 0.0, time_offset: float = 0.0, source_id: str | None = None) -> None:
        key, name = parse_lsl_url(url)
        if key != "name":
            raise MarkerDataError(f"url: {url!r} names no stream; write lsl://name=NAME")
        if not (math.isfinite(rate) and rate >= 0):
            raise MarkerDataError(f"rate: {rate!r} Hz is not >= 0; give the source's rate, or 0 for irregular")
        pylsl = _import_pylsl(url)
        names, units, types, index = _estimate_table(model)
        expected = estimate_channel_names(model)
        if names != expected:  # a guard: the table above must follow angle_columns
            raise RuntimeError(f"LslPublisher channels {names} differ from the angle CSV's {expected}")
        self.url = url
        self.names: tuple[str, ...] = tuple(names)
        self.time_offset = float(time_offset)
        self.sent = 0
        self._index = index
        self._row = np.zeros((1, len(names)))
        info = pylsl.StreamInfo(name, "JointAngles", len(names), float(rate), pylsl.cf_double64, source_id or f"artic-est-{name}")
        channels = info.desc().append_child("channels")
        for label, unit, kind in zip(names, units, types):
            channels.append_child("channel").append_child_value("label", label).append_child_value("unit", unit).append_child_value(
                "type", kind
            )
        info.desc().append_child("acquisition").append_child_value("manufacturer", "artic-est").append_child_value("model", "JerkEKF")
        self._outlet: Any = pylsl.StreamOutlet(info)

    def send(self, estimate: Estimate) -> None:
        """Push an `ekf.Estimate` (time, q, q_std, nis, used) as one sample stamped time + time_offset."""
        row, index = self._row[0], self._index
        q = estimate.q
        row[index["q_cols"]] = q[index["q"]]
        if len(index["angle"]):
            row[index["angle_cols"]] = np.arctan2(q[index["angle"] + 1], q[index["angle"]])
        row[index["std_cols"]] = estimate.q_std[index["std"]]
        row[-2] = estimate.nis
        row[-1] = np.count_nonzero(estimate.used)
        self._outlet.push_chunk(self._row, estimate.time + self.time_offset)
        self.sent += 1

    def have_consumers(self) -> bool:
        """True while an inlet is connected."""
        return bool(self._outlet is not None and self._outlet.have_consumers())

    def close(self) -> None:
        """Destroy the outlet (its consumers lose the stream)."""
        self._outlet = None

    def __enter__(self) -> LslPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
