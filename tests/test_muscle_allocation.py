"""The compiled Lawson-Hanson NNLS of the allocator against scipy.optimize.nnls."""
import numpy as np
from scipy.optimize import nnls as scipy_nnls

from esc_testbed.controllers.muscle_allocation import ACTIVATION_WEIGHT, LegAllocator, nnls


def _solve(a, b):
    x = np.empty(a.shape[1])
    assert nnls(a, b, x, 500)
    return x


def test_nnls_matches_scipy_on_allocation_problems():
    """The allocator's problems (3 torque rows + activation rows: unique optimum), with zeroed
    (reflex) and dependent moment-arm columns: the same solution to round-off."""
    rng = np.random.default_rng(0)
    for k in range(2000):
        p = rng.normal(0.0, 40.0, (3, 9)) * (rng.random((3, 9)) < 0.7)
        if k % 3 == 0:
            p[:, 6:] = 0.0
        if k % 5 == 0:
            p[:, 1] = 2.0 * p[:, 0]
        a = np.vstack([p, np.sqrt(ACTIVATION_WEIGHT) * np.eye(9)])
        b = np.concatenate([rng.normal(0.0, 30.0, 3), np.zeros(9)])
        expected, _ = scipy_nnls(a, b)
        assert np.abs(_solve(a, b) - expected).max() <= 1e-9 * max(1.0, np.abs(expected).max())


def test_nnls_reaches_scipy_optimum_on_general_and_rank_deficient_problems():
    """Tall, wide and rank-deficient matrices: nonnegative, and as low a residual as scipy's."""
    rng = np.random.default_rng(1)
    for k in range(2000):
        m, n = rng.integers(2, 15, 2)
        a, b = rng.normal(size=(m, n)), rng.normal(size=m)
        if k % 2 == 0 and n >= 3:
            a[:, 0] = 0.5 * a[:, 1] + a[:, 2]
        x = _solve(a, b)
        expected, _ = scipy_nnls(a, b)
        assert x.min() >= 0.0
        assert np.linalg.norm(a @ x - b) <= np.linalg.norm(a @ expected - b) + 1e-12 * np.linalg.norm(b)


def test_leg_allocator_pins_saturated_muscles_at_one():
    alloc = LegAllocator(9)
    arm = np.zeros((3, 9))
    arm[0, 0] = 10.0                    # one weak muscle asked for far more than it can give
    act, reserve = alloc.solve(arm, np.array([500.0, 0.0, 0.0]))
    assert act[0] == 1.0 and np.all(act[1:] == 0.0)
    assert reserve[0] == alloc.k_res * (500.0 - 10.0)
