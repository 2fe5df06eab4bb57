"""Compiled joint limits: each bounded coordinate held inside its range, a Euclidean q advanced within it."""

from __future__ import annotations

import numpy as np

from .jit import _jit


@_jit
def enforce_limits(
    q: np.ndarray, va: np.ndarray, q_index: np.ndarray, v_index: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> None:
    """Hold each bounded coordinate inside [lower, upper]; at a bound, no velocity or acceleration outwards.

    q_index, v_index (B,) map each bounded one-coordinate joint to q (nq,) and tangent (nv,) entries.
    """
    nv = va.shape[0] // 2
    for b in range(q_index.shape[0]):
        i, k = q_index[b], v_index[b]
        if q[i] < lower[b]:
            q[i] = lower[b]
            va[k] = max(va[k], 0.0)
            va[nv + k] = max(va[nv + k], 0.0)
        elif q[i] > upper[b]:
            q[i] = upper[b]
            va[k] = min(va[k], 0.0)
            va[nv + k] = min(va[nv + k], 0.0)


@_jit
def advance_euclidean(
    q: np.ndarray, dq: np.ndarray, va: np.ndarray, q_index: np.ndarray, v_index: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """q + dq as a new array, inside the limits (`enforce_limits`): pin.integrate for a model with nq == nv."""
    out = q + dq
    enforce_limits(out, va, q_index, v_index, lower, upper)
    return out
