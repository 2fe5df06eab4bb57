"""The body: a URDF with markers on Pinocchio, its parameters and joints, one frame's IK.

Modules, each importing only those listed before it (and `config/`, `kernels/`):

    plugins.py      the reference plugins (plugins/<name>/model.yaml, from a checkout or the wheel)
    joints.py       JointTable: each tracked joint's indices, kind, unit, limits, span, display
    parameters.py   the parameter vector p: names, prior means, bounds, stds; the config's covariance
    layout.py       MarkerLayout: where the markers and segments sit on the Pinocchio tree
    model.py        MarkerModel: URDF + markers + parameters; h, dh/dq, dh/dp; the frozen joint table
    ik.py           one frame's pose from its markers (damped Gauss-Newton), the base aligned
    description.py  what `check` says of a model
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

if TYPE_CHECKING:
    from .description import describe
    from .ik import IKResult, solve_ik
    from .joints import JointTable
    from .layout import MarkerLayout
    from .model import MarkerModel
    from .parameters import Parameters

_LAZY = {  # public name -> the submodule that defines it
    "describe": "description",
    "IKResult": "ik",
    "solve_ik": "ik",
    "JointTable": "joints",
    "MarkerLayout": "layout",
    "MarkerModel": "model",
    "Parameters": "parameters",
}

__all__ = [
    "IKResult",
    "JointTable",
    "MarkerLayout",
    "MarkerModel",
    "Parameters",
    "describe",
    "solve_ik",
]


__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
