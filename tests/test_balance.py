"""planner.centroidal.balance: the zero-moment-point form of eq (1) on the flat mat, and the COM moved
back over its support, checked against the independent force LP of planner.bench.physics
(scipy HiGHS, its own friction rays)."""
from __future__ import annotations

import numpy as np

from planner.bench.physics import force_residual
from planner.centroidal import balance
from planner.centroidal.settings import ACCELERATION
from planner.wholebody.motion import runs

DT = 0.02
MASS = 90.0
MU = 0.6
# one Talos sole (20 x 13 cm) on the mat
SOLE = np.array([[0.1, 0.065, 0.0], [0.1, -0.065, 0.0], [-0.1, -0.065, 0.0], [-0.1, 0.065, 0.0]])


def _lp_valid(points, com, acc) -> bool:
    return force_residual(points, np.full(len(points), MU), com, acc, MASS) <= 1e-6


def _accelerations(C):
    acc = np.zeros_like(C)
    acc[1:-1] = (C[2:] - 2.0 * C[1:-1] + C[:-2]) / DT ** 2
    acc[0], acc[-1] = acc[1], acc[-2]
    return acc


def test_the_zero_moment_point_test_agrees_with_the_force_lp_on_random_frames():
    rng = np.random.default_rng(3)
    support = balance.support_of(SOLE, MU)
    for _ in range(200):
        com = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1.0)])
        acc = rng.normal(0.0, 2.0, 3)
        if rng.uniform() < 0.1:
            acc[2] = -rng.uniform(9.0, 12.0)     # near or beyond free fall
        C = np.array([com, com, com + acc * DT ** 2])      # the middle frame has acceleration acc
        inside = balance.balance_margins(C, DT, [support] * 3)[1] >= 0.0
        assert inside == _lp_valid(SOLE, com, acc), (com, acc)


def test_a_hull_without_area_gives_no_support():
    assert balance.support_of(np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]]), MU) is None
    assert balance.support_of(np.array([[0.1, 0.1, 0.0]] * 3), MU) is None


def _wobble(n=80, amplitude=0.012):
    """A COM over the sole whose sideways wobble (period 0.4 s) puts the zero-moment point
    outside it, though every position is well inside (static balance holds throughout)."""
    t = np.arange(n) * DT
    ramp = np.clip(np.minimum(t, t[-1] - t) / 0.3, 0.0, 1.0)
    C = np.column_stack([0.02 * np.sin(np.pi * t / t[-1]),
                         amplitude * ramp * np.sin(2 * np.pi * t / 0.4), np.full(n, 0.88)])
    return C, C * np.array([1.0, 0.0, 1.0])    # the curve it tracks: no wobble


def test_a_wobbling_com_is_moved_back_over_its_sole_on_every_frame():
    C, R = _wobble()
    supports = [balance.support_of(SOLE, MU)] * len(C)
    acc = _accelerations(C)
    assert not all(_lp_valid(SOLE, c, a) for c, a in zip(C, acc))      # the case is real
    out = balance.rebalanced_com(C, DT, supports, R, 0.007, 0.02)
    assert out is not None
    acc = _accelerations(out)
    assert all(_lp_valid(SOLE, c, a) for c, a in zip(out, acc))
    assert np.all(np.abs(out - R)[:, :2] <= 0.007 + 1e-9)
    np.testing.assert_array_equal(out[:, 2], C[:, 2])                  # heights are held
    np.testing.assert_array_equal(out[:2], C[:2])                      # and the ends
    np.testing.assert_array_equal(out[-2:], C[-2:])


def test_a_com_already_in_balance_is_left_alone():
    C, R = _wobble(amplitude=0.001)
    assert balance.rebalanced_com(C, DT, [balance.support_of(SOLE, MU)] * len(C), R, 0.007, 0.02) is None


def test_a_com_snapping_down_is_smoothed_within_its_height_tolerance():
    # the COM drops 2 cm in one frame: a vertical acceleration beyond g
    C, R = _wobble(amplitude=0.001)
    C[40:, 2] -= 0.02
    supports = [balance.support_of(SOLE, MU)] * len(C)
    assert not all(_lp_valid(SOLE, c, a) for c, a in zip(C, _accelerations(C)))
    out = balance.rebalanced_com(C, DT, supports, R, 0.007, 0.02)
    assert out is not None
    acc = _accelerations(out)
    assert all(_lp_valid(SOLE, c, a) for c, a in zip(out, acc))
    assert np.linalg.norm(acc, axis=1).max() <= ACCELERATION + 1e-6
    assert np.all(np.abs(out - R)[:, 2] <= np.maximum(np.abs(C - R)[:, 2], 0.02) + 1e-9)


def test_a_window_that_cannot_be_rebalanced_keeps_its_frames():
    # the wobble, with the sole replaced by a segment (no area) on the frames around it
    C, R = _wobble()
    supports = [balance.support_of(SOLE, MU)] * len(C)
    bad = np.flatnonzero(balance.balance_margins(C, DT, supports) < 0.0)
    for k in range(bad[0] - 1, bad[0] + 2):
        supports[k] = None
    out = balance.rebalanced_com(C, DT, supports, R, 0.007, 0.02)
    if out is not None:      # the other windows may move: not the one around the segment
        np.testing.assert_array_equal(out[bad[0] - 12:bad[0] + 12], C[bad[0] - 12:bad[0] + 12])


def test_a_com_shaken_faster_than_friction_allows_is_calmed_within_its_tolerance():
    # a wide support (the zero-moment point stays inside it) but horizontal accelerations
    # of 7 m/s^2, beyond mu g: only the friction condition is broken
    square = np.array([[0.5, 0.5, 0.0], [0.5, -0.5, 0.0], [-0.5, -0.5, 0.0], [-0.5, 0.5, 0.0]])
    n = 60
    t = np.arange(n) * DT
    ramp = np.clip(np.minimum(t, t[-1] - t) / 0.2, 0.0, 1.0)
    C = np.column_stack([0.03 * ramp * np.sin(2 * np.pi * t / 0.4), np.zeros(n), np.full(n, 0.6)])
    R = C * np.array([0.0, 0.0, 1.0])
    supports = [balance.support_of(square, MU)] * n
    acc = _accelerations(C)
    assert not all(_lp_valid(square, c, a) for c, a in zip(C, acc))
    out = balance.rebalanced_com(C, DT, supports, R, 0.007, 0.02)
    assert out is not None
    assert all(_lp_valid(square, c, a) for c, a in zip(out, _accelerations(out)))
    # a frame farther than the tolerance from its curve (the shaking) moves no farther
    before, after = np.abs(C - R)[:, :2], np.abs(out - R)[:, :2]
    assert np.all(after <= np.maximum(before, 0.007) + 1e-9)


def test_frames_moved_by_a_rebalance_come_in_runs_and_no_frame_makes_no_run():
    assert runs(np.array([], int)) == []
    got = runs(np.array([2, 3, 4, 9, 11, 12]))
    assert [r.tolist() for r in got] == [[2, 3, 4], [9], [11, 12]]
