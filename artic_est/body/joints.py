"""JointTable: what the code needs to know of each tracked joint, built once per model.

One row per tracked joint, in `MarkerModel.joint_names` order (the config's `joints:` order, not
necessarily Pinocchio's tree order). A floating base is not a row: it is q[0:7], v[0:6] (see
`model.py`). The table is read, never recomputed: `MarkerModel.joint_table` builds it once.

Display conversions (`DISPLAY`): an angle shows in [deg], a length in [mm]. Files keep their own
units (an angles CSV with `--degrees` and OpenSim's files write prismatic joints in [m]).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

ANGLE_DISPLAY = (float(np.degrees(1.0)), "deg")
"""Factor from [rad] to the displayed unit, and its name."""
LENGTH_DISPLAY = (1000.0, "mm")
"""Factor from [m] to the displayed unit, and its name."""
DISPLAY = {"rad": ANGLE_DISPLAY, "m": LENGTH_DISPLAY}
"""SI unit ('rad' or 'm') -> (factor to the displayed unit, its name)."""
CONTINUOUS_SPAN = 2.0 * np.pi
"""Span [rad] of a continuous joint: its angle lives in (-π, π]."""


def _frozen(values: npt.ArrayLike, dtype: type) -> np.ndarray:
    out: np.ndarray = np.array(values, dtype=dtype)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class JointTable:
    """The tracked joints of a model, one row each (J rows); every array is read-only.

    Attributes:
        names: Joint names (J,).
        kinds: URDF types (J,): 'revolute', 'continuous' or 'prismatic'.
        units: Unit of each joint's value (J,): 'rad', or 'm' for a prismatic joint.
        q_index: First index of each joint in the configuration q (J,).
        v_index: Index of each joint in the tangent space (J,) (velocities, q_std, Jacobian columns).
        nq: Width of each joint in q (J,): 1, or 2 for a continuous joint (cos, sin).
        nv: Width of each joint in the tangent space (J,): 1.
        lower: Lower limit (J,) [rad] or [m]; -inf where unbounded (a continuous joint always).
        upper: Upper limit (J,) [rad] or [m]; inf where unbounded (a continuous joint always).
        span: Width of the limits, upper - lower (J,) [rad] or [m]: 2π for a continuous joint,
            inf for an unbounded one-coordinate joint.
        max_variance: Largest variance (J,) [rad²] or [m²] the filter lets a joint reach:
            (span / 2)², inf where the span is infinite.
        prismatic: True for a prismatic joint (J,).
        continuous: True for a continuous joint (J,) (two coordinates in q).
        display_scale: Factor (J,) from the joint's unit to its displayed one (`DISPLAY`):
            180/π for an angle ([deg]), 1000 for a length ([mm]).
        display_units: Displayed unit (J,): 'deg' or 'mm'.
    """

    names: tuple[str, ...]
    kinds: tuple[str, ...]
    units: tuple[str, ...]
    q_index: IntArray
    v_index: IntArray
    nq: IntArray
    nv: IntArray
    lower: Array
    upper: Array
    span: Array
    max_variance: Array
    prismatic: BoolArray
    continuous: BoolArray
    display_scale: Array
    display_units: tuple[str, ...]

    @classmethod
    def build(
        cls,
        names: Sequence[str],
        kinds: Sequence[str],
        q_index: Sequence[int],
        v_index: Sequence[int],
        nq: Sequence[int],
        nv: Sequence[int],
        q_lower: Array,
        q_upper: Array,
    ) -> JointTable:
        """The table of joints given per row (name, URDF type, Pinocchio's idx_q / idx_v / nq / nv) and the
        model's configuration limits q_lower, q_upper (nq,) (±inf where unbounded)."""
        q_at = np.array(q_index, dtype=np.int64)
        widths = np.array(nq, dtype=np.int64)
        continuous = widths == 2
        lower = np.where(continuous, -np.inf, np.asarray(q_lower, dtype=float)[q_at])
        upper = np.where(continuous, np.inf, np.asarray(q_upper, dtype=float)[q_at])
        span = np.where(continuous, CONTINUOUS_SPAN, upper - lower)
        max_variance = np.where(np.isfinite(span), (0.5 * span) ** 2, np.inf)
        units = tuple("m" if kind == "prismatic" else "rad" for kind in kinds)
        return cls(
            names=tuple(names),
            kinds=tuple(kinds),
            units=units,
            q_index=_frozen(q_at, np.int64),
            v_index=_frozen(v_index, np.int64),
            nq=_frozen(widths, np.int64),
            nv=_frozen(nv, np.int64),
            lower=_frozen(lower, np.float64),
            upper=_frozen(upper, np.float64),
            span=_frozen(span, np.float64),
            max_variance=_frozen(max_variance, np.float64),
            prismatic=_frozen([kind == "prismatic" for kind in kinds], np.bool_),
            continuous=_frozen(continuous, np.bool_),
            display_scale=_frozen([DISPLAY[u][0] for u in units], np.float64),
            display_units=tuple(DISPLAY[u][1] for u in units),
        )

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Row of a tracked joint, or ValueError listing the tracked joints."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"'{name}' is not a tracked joint; tracked joints: {list(self.names)}") from None

    def values(self, q: npt.ArrayLike) -> Array:
        """One value per joint (..., J) [rad] or [m] of configurations q (..., nq): a continuous joint's angle
        is arctan2(sin, cos) of its two coordinates."""
        q = np.asarray(q, dtype=float)
        out = q[..., self.q_index]
        if self.continuous.any():
            k = self.q_index[self.continuous]
            out[..., self.continuous] = np.arctan2(q[..., k + 1], q[..., k])
        return out
