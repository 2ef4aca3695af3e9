"""The retiming LP (planner/wholebody/retiming.py): a path slowed down around its jolts keeps every
joint's acceleration within the bound and the zero-moment point inside the support.

Each check recomputes the physics itself from the new frame times: velocities of each
segment, accelerations as their differences over the mean of the two segments' durations,
the zero-moment point from those, against the support's own bounds. None of it goes
through the LP's linearised rows.
"""
from __future__ import annotations

import numpy as np

from planner.centroidal.balance import support_of
from planner.centroidal.settings import GRAVITY
from planner.wholebody import retiming
from planner.wholebody.settings import (
    DRIFT_TOLERANCE,
    RETIME_MAX_RATE_STEP,
    RETIME_REACH,
    RETIME_REPAIR_REACH,
)
from tests.helpers import standing_frames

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
    assert np.allclose(y[:100 - RETIME_REACH], 1.0) and y[98:102].min() < 0.9
    assert np.all(np.abs(np.diff(y)) <= RETIME_MAX_RATE_STEP + 1e-9)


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


# --- a resampled frame pushed out of a collision (planner.wholebody.motion._spread_repairs) ---------

def _com_accelerations(ch, Q: np.ndarray) -> np.ndarray:
    import pinocchio as pin
    data = ch.model.createData()
    C = np.array([pin.centerOfMass(ch.model, data, q).copy() for q in Q])
    return np.linalg.norm(np.diff(C, 2, axis=0), axis=1) / DT ** 2


def _joint_accelerations(ch, Q: np.ndarray) -> np.ndarray:
    import pinocchio as pin
    V = np.array([pin.difference(ch.model, Q[k], Q[k + 1]) for k in range(len(Q) - 1)])[:, 6:] / DT
    return np.abs(np.diff(V, axis=0)).max(axis=1) / DT


def test_a_resampled_frame_pushed_out_of_a_collision_carries_its_neighbours_along():
    # HyQ, seed 3, turn 25 of the bench games: a resampled frame was pushed 4 mrad out of a
    # collision, alone, its COM 2 mm off its neighbours' (10 m/s^2, out of the support):
    # the retimed motion was rejected and the move kept its 97 rad/s^2 jolt. Here a frame
    # of a standing HyQ takes such a correction (the base 2 mm forward, the feet held)
    import pinocchio as pin

    from planner.wholebody import motion
    from planner.wholebody.smoothing import project_holds

    n, j = 21, 10
    ch, scene, kin, settings, frames = standing_frames("hyq", n, DT)
    model, data = ch.model, ch.model.createData()
    S = np.tile(ch.q_ref, (n, 1))
    shifted = pin.integrate(model, ch.q_ref, np.r_[0.002, np.zeros(model.nv - 1)])
    S[j] = project_holds(model, data, shifted, frames.holds[j], iterations=8)
    repairs = np.zeros((n, model.nv))
    repairs[j] = pin.difference(model, ch.q_ref, S[j])
    figures = [motion._frame_figures(scene, kin, q, frames, k) for k, q in enumerate(S)]
    alone_com, alone_joints = _com_accelerations(ch, S).max(), _joint_accelerations(ch, S).max()
    assert alone_com > 5.0 and alone_joints > 10.0, (alone_com, alone_joints)

    out, figs = motion._spread_repairs(scene, kin, settings, S, figures, frames, repairs)
    # the repaired frame keeps its correction, the others take a share falling off linearly
    assert np.allclose(out[j], S[j])
    reach = RETIME_REPAIR_REACH
    shares = [np.linalg.norm(pin.difference(model, ch.q_ref, out[k])) / np.linalg.norm(repairs[j])
              for k in range(n)]
    for k in range(n):
        expected = max(0.0, 1.0 - abs(k - j) / (reach + 1.0))
        assert abs(shares[k] - expected) < 0.05, (k, shares[k], expected)
    # the COM and joint jolts, recomputed from the frames: the second differences of a
    # triangle of half-width reach + 1 are 1 / (reach + 1) of a single frame's (2 h / (reach
    # + 1) at its top against 2 h), to first order in the correction
    bound = 1.1 / (reach + 1.0)
    assert _com_accelerations(ch, out).max() <= bound * alone_com
    assert _joint_accelerations(ch, out).max() <= bound * alone_joints
    # the feet stay where they were, and the figures are those of the new frames
    for k in range(n):
        assert figs[k].drift <= DRIFT_TOLERANCE
        assert np.allclose(figs[k].com, pin.centerOfMass(model, data, out[k]))



def test_a_move_whose_joints_still_jerk_after_retiming_is_refused_with_the_reason():
    """turn._jerk_fault: the engine's last word on a move's joint accelerations, by the same
    finite differences as the bench's physics check (recomputed here from the joint
    positions), not the retiming's own figures."""
    import types

    import pinocchio as pin

    from planner.characters import load_character
    from planner.game.turn import _jerk_fault

    ch = load_character("hyq")
    limit = ch.config["motion"]["joint_acceleration"]
    n, j = 12, 7 + 2                  # a knee-ish joint's position index in q
    times = np.arange(n) * DT
    for step, refused in ((0.9, True), (0.7, False)):     # rad/s gained in one 50 Hz frame
        Q = np.repeat(ch.q_ref[None, :], n, axis=0)
        Q[6:, j] += step * (np.arange(n - 6) + 1) * DT   # at rest, then `step` rad/s
        X = np.array([pin.difference(ch.model, Q[0], q)[6:] for q in Q])
        peak = np.abs(_accelerations(X, times)).max()
        assert abs(peak - step / DT) < 1e-6 and (peak > limit) == refused
        reason = _jerk_fault(ch, types.SimpleNamespace(q=Q, times=times))
        assert bool(reason) == refused, (step, reason)
        if refused:
            assert f"{peak:.0f} rad/s^2" in reason


def _two_jolt_path() -> np.ndarray:
    """Joint 0 set in motion at once at frame 50 and stopped at once at frame 130, joint 1
    at a steady 0.5 rad/s: two slowed runs, apart."""
    n = 200
    k = np.arange(n)
    q0 = np.clip(k - 50, 0, 80) * 2.0 * DT
    return np.column_stack([q0, 0.5 * k * DT])


def test_each_slowed_run_is_rounded_to_whole_frames_so_the_frames_around_it_fall_on_old_ones():
    Q = _two_jolt_path()
    C = np.column_stack([np.zeros(len(Q)), np.zeros(len(Q)), np.full(len(Q), 0.9)])
    y = retiming.segment_rates(np.diff(Q, axis=0), C, DT, [None] * len(Q), LIMIT, NO_COM_BOUND)
    assert y is not None
    z = retiming.whole_frames(y)
    # the old time law and the new, in frames (each segment lasts 1 / sqrt(rate) frames)
    old = np.concatenate([[0.0], np.cumsum(1.0 / np.sqrt(y))])
    new = np.concatenate([[0.0], np.cumsum(1.0 / np.sqrt(z))])
    assert old[-1] % 1.0 > 1e-3, "the LP's own law should not already end on a frame"
    assert abs(new[-1] - round(new[-1])) < 1e-9
    # only slower, by less than a frame per run, and no steeper than the LP's rates
    assert np.all(z <= y + 1e-15)
    assert 0.0 < new[-1] - old[-1] < 2.0
    assert np.all(np.abs(np.diff(z)) <= RETIME_MAX_RATE_STEP + 1e-9)
    # every frame between unscaled segments is a whole number of frames into the motion
    # (so the resampling finds an old frame there), and most frames are such frames
    outside = [k for k in range(1, len(z)) if z[k - 1] == 1.0 and z[k] == 1.0]
    assert len(outside) > len(z) / 2
    for k in outside:
        assert abs(new[k] - round(new[k])) < 1e-9, k
    # still within the bound, recomputed from the new frame times
    acc = np.abs(_accelerations(Q, new * DT))
    assert acc.max() <= LIMIT * 1.03, acc.max()


def test_retimed_frames_that_fall_on_old_frames_are_those_frames_unchanged():
    """planner.wholebody.motion._retime on a standing Talos whose arm is set in motion at
    once: the frames before and after the slowed stretch are the old frames bit for bit,
    with their figures, and the new frames keep the joints within the bound."""
    import pinocchio as pin

    from planner.wholebody import motion

    n = 120
    ch, scene, kin, settings, frames = standing_frames("talos", n, DT)
    model = ch.model
    joint = model.joints[model.getJointId("arm_left_1_joint")]
    steady = model.joints[model.getJointId("arm_right_1_joint")]
    Q = np.tile(ch.q_ref, (n, 1))
    Q[60:, joint.idx_q] += np.arange(1, n - 59) * 0.5 * DT  # 0.5 rad/s from rest at once
    Q[:, steady.idx_q] -= np.arange(n) * 0.1 * DT  # every frame a posture of its own
    figures = [motion._frame_figures(scene, kin, q, frames, k) for k, q in enumerate(Q)]
    com = np.array([f.com for f in figures])
    limit = 10.0
    out = motion._retime(scene, kin, settings, Q, figures, frames, frames.times, lambda t: com[0], limit, 1.0)
    assert out is not None
    kept = 0
    for m, q in enumerate(out.Q):
        old = np.flatnonzero(np.all(Q == q, axis=1))
        if old.size:
            kept += 1
            assert any(out.figures[m] is figures[k] for k in old), m
    assert kept > n / 2, kept
    X = np.array([pin.difference(model, out.Q[0], q)[6:] for q in out.Q])
    assert np.abs(_accelerations(X, out.times)).max() <= limit * 1.05
