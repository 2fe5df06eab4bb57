"""The numba decorator every kernel uses, with its on-disk cache (beside each module, in __pycache__).

A kernel calling one of another module imports it at module level, so numba compiles the call
into the caller. numba's cache checks only the caller's own file: after editing `update`'s
`_innovation3` / `_mahalanobis3` (called by `assignment` and `consider`), `update._hand_out` or
`prediction.scale_coordinate` (called by `consider`), or `prediction.jerk_transition` (called by
`smoother`), delete `artic_est/kernels/__pycache__` so the callers are compiled again.
"""

from __future__ import annotations

import os

import numba

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


def compiled() -> bool:
    """True when numba's on-disk cache of these kernels exists (False: the first use compiles, ~20 s)."""
    from .update import gated_update  # here, not at the top: update.py imports this module

    try:
        return os.path.exists(gated_update._cache._cache_file._index_path)  # type: ignore[attr-defined]  # numba's private cache, not in its types
    except AttributeError:  # another numba's cache layout: say nothing
        return True
