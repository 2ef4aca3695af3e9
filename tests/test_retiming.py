"""The retiming LP (planner/retiming.py): a path slowed down around its jolts keeps every
joint's acceleration within the bound and the zero-moment point inside the support.

Each check recomputes the physics itself from the new frame times: velocities of each
segment, accelerations as their differences over the mean of the two segments' durations,
the zero-moment point from those, against the support's own bounds. None of it goes
through the LP's linearised rows.
"""
from __future__ import annotations

import numpy as np

from planner import retiming
from planner.balance import GRAVITY, support_of

DT = 0.02
LIMIT = 36.0
NO_COM_BOUND = (1e3, 1e3)


def _accelerations(X: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Finite-difference accelerations at the interior frames of positions X at `times`."""
    h = np.diff(times)
    v = np.diff(X, axis=0) / h[:, None]
    return np.diff(v, axis=0) / ((h[1:] + h[:-1]) / 2.0)[:, None]


def _jolt_path(n: int = 80, start: int = 40, speed: float = 2.0) -> np.ndarray:
    """Joint positions (n, 2): joint 0 at rest, then at `speed` rad/s from frame `start`
    on (100 rad/s^2 in one frame); joint 1 at a steady 0.5 rad/s."""
    t = np.arange(n) * DT
    q0 = np.where(np.arange(n) > start, (np.arange(n) - start) * speed * DT, 0.0)
    return np.column_stack([q0, 0.5 * t])


def test_a_joint_set_in_motion_at_once_is_slowed_down_to_the_bound():
    Q = _jolt_path(160, start=100)
    D = np.diff(Q, axis=0)
    C = np.column_stack([np.zeros(len(Q)), np.zeros(len(Q)), np.full(len(Q), 0.9)])
    assert np.abs(_accelerations(Q, np.arange(len(Q)) * DT)).max() > 2.5 * LIMIT
    y = retiming.segment_rates(D, C, DT, [None] * len(Q), LIMIT, NO_COM_BOUND)
    assert y is not None
    times = retiming.frame_times(y, DT)
    acc = np.abs(_accelerations(Q, times))
    # the LP's rows are exact to second order in the change of y between segments
    assert acc.max() <= LIMIT * 1.03, acc.max()
    # slowed only around the jolt: far from it the frames keep their rate
    assert np.allclose(y[:100 - retiming.REACH], 1.0) and y[98:102].min() < 0.9
    assert np.all(np.abs(np.diff(y)) <= retiming.MAX_RATE_STEP + 1e-9)


def test_a_smooth_path_keeps_its_time_law():
    t = np.arange(60) * DT
    Q = np.column_stack([np.sin(t), 0.3 * t ** 2])       # accelerations of 1 rad/s^2 at most
    C = np.column_stack([np.zeros(60), np.zeros(60), np.full(60, 0.9)])
    assert retiming.segment_rates(np.diff(Q, axis=0), C, DT, [None] * 60, LIMIT, NO_COM_BOUND) is None


def _moving_support(C: np.ndarray, half_width: float):
    """Per frame, a support square of `half_width` about the frame's own COM (x, y)."""
    out = []
    for c in C:
        corners = [(c[0] + sx * half_width, c[1] + sy * half_width, 0.0)
                   for sx in (-1, 1) for sy in (-1, 1)]
        out.append(support_of(np.array(corners), 0.7))
    return out


def _zmp_inside(C: np.ndarray, times: np.ndarray, half_width: float) -> np.ndarray:
    """Per interior frame, how far (m) the zero-moment point is inside its square."""
    a = _accelerations(C, times)
    c = C[1:-1]
    zmp = c[:, :2] - c[:, 2:3] * a[:, :2] / (GRAVITY + a[:, 2:3])
    return half_width - np.abs(zmp - c[:, :2]).max(axis=1)


def test_slowing_down_under_a_moving_com_keeps_the_zero_moment_point_inside():
    # The COM glides at 0.3 m/s over a support 6 cm wide that moves with it: at rest the
    # frames are balanced, but stopping the COM quickly (which a joint jolt asks for)
    # would throw the zero-moment point 9 cm per m/s^2 of deceleration
    n = 120
    Q = _jolt_path(n, start=60, speed=2.5)
    C = np.column_stack([0.3 * np.arange(n) * DT, np.zeros(n), np.full(n, 0.9)])
    half = 0.03
    supports = _moving_support(C, half)
    free = retiming.segment_rates(np.diff(Q, axis=0), C, DT, [None] * n, LIMIT, NO_COM_BOUND)
    balanced = retiming.segment_rates(np.diff(Q, axis=0), C, DT, supports, LIMIT, NO_COM_BOUND)
    assert free is not None and balanced is not None
    # without the balance rows the same jolt is braked hard enough to tip the body over
    assert _zmp_inside(C, retiming.frame_times(free, DT), half).min() < 0.0
    times = retiming.frame_times(balanced, DT)
    assert _zmp_inside(C, times, half).min() >= -2e-4
    assert np.abs(_accelerations(Q, times)).max() <= LIMIT * 1.05
