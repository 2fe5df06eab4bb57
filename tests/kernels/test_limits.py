"""The joint-limit kernels (kernels/limits.py): a bounded coordinate held in its range, nothing moving outwards at a bound."""

from __future__ import annotations

import numpy as np

from artic_est.kernels.limits import advance_euclidean, enforce_limits

from conftest import assert_close

Q_INDEX, V_INDEX = np.array([0, 2]), np.array([0, 2])  # coordinates 0 and 2 bounded, 1 free
LOWER, UPPER = np.array([-1.0, 0.0]), np.array([1.0, 0.5])


def test_coordinates_beyond_a_bound_are_put_on_it_and_stop_moving_outwards() -> None:
    q = np.array([1.5, 7.0, -0.2])
    va = np.array([2.0, 3.0, -1.0, 4.0, 5.0, 6.0])  # [qd | qdd]
    enforce_limits(q, va, Q_INDEX, V_INDEX, LOWER, UPPER)
    assert_close(q, [1.0, 7.0, 0.0], atol=0)
    assert_close(va, [0.0, 3.0, 0.0, 0.0, 5.0, 6.0], atol=0)  # at the upper bound no qd, qdd > 0; at the lower none < 0


def test_inside_the_limits_and_moving_inwards_nothing_changes() -> None:
    q, va = np.array([1.5, 0.0, -0.2]), np.array([-2.0, 0.0, 1.0, -4.0, 0.0, 6.0])
    enforce_limits(q, va, Q_INDEX, V_INDEX, LOWER, UPPER)
    assert_close(va, [-2.0, 0.0, 1.0, -4.0, 0.0, 6.0], atol=0)  # inwards: kept
    inside, still = np.array([0.3, 9.0, 0.25]), va.copy()
    enforce_limits(inside, still, Q_INDEX, V_INDEX, LOWER, UPPER)
    assert_close(inside, [0.3, 9.0, 0.25], atol=0)
    assert_close(still, va, atol=0)


def test_advance_euclidean_returns_a_new_q_inside_the_limits() -> None:
    q, dq, va = np.array([0.9, 0.0, 0.1]), np.array([0.2, 1.0, -0.05]), np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    out = advance_euclidean(q, dq, va, Q_INDEX, V_INDEX, LOWER, UPPER)
    assert_close(out, [1.0, 1.0, 0.05], atol=1e-15)
    assert_close(q, [0.9, 0.0, 0.1], atol=0)  # q left alone
    assert va[0] == 0.0  # the velocity stopped at the bound
