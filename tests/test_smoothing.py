"""Temporal smoothing of tracked motions (planner.wholebody.smoothing): the frame-rate zigzag goes,
slow motion stays, the ends and the held contacts are kept.

Figures are checked against closed forms (a Gaussian filter's gain on a sine) and against
forward kinematics of the smoothed frames."""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from planner.characters import load_character
from planner.wholebody.smoothing import Hold, eased_off, filter_tangent, low_pass, smooth_frames


def test_the_filter_removes_a_frame_rate_zigzag_and_passes_a_slow_sine_with_the_gaussian_gain():
    n, sigma, period = 400, 2.0, 50.0
    k = np.arange(n, dtype=float)
    slow = np.sin(2 * np.pi * k / period)
    zigzag = 0.02 * (-1.0) ** k
    Y = low_pass((slow + zigzag)[:, None], sigma)[:, 0]
    inner = slice(50, n - 50)
    # a Gaussian of standard deviation s multiplies a sine of period P by exp(-2 pi^2 s^2 / P^2)
    # (sampled: the discrete kernel's own transfer function, summed here directly)
    taps = np.arange(-6, 7, dtype=float)
    w = np.exp(-0.5 * (taps / sigma) ** 2)
    gain = float(np.sum(w * np.cos(2 * np.pi * taps / period)) / np.sum(w))
    zig_gain = abs(float(np.sum(w * np.cos(np.pi * taps)) / np.sum(w)))
    assert abs(gain - np.exp(-2 * np.pi ** 2 * sigma ** 2 / period ** 2)) < 1e-3
    np.testing.assert_allclose(Y[inner], gain * slow[inner] + zig_gain * zigzag[inner], atol=1e-9)
    assert np.max(np.abs(Y[inner] - gain * slow[inner])) < 1e-3 * 0.02   # the zigzag is gone


def test_the_first_and_last_frames_are_kept_and_the_share_blends_the_filter_off():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 3))
    Y = filter_tangent(X, 2.0)
    np.testing.assert_array_equal(Y[0], X[0])
    np.testing.assert_array_equal(Y[-1], X[-1])
    share = np.ones(60)
    share[30] = 0.0
    Z = filter_tangent(X, 2.0, share)
    np.testing.assert_array_equal(Z[30], X[30])
    np.testing.assert_allclose(Z[20], Y[20])


def test_eased_off_is_zero_around_the_marked_frames_and_climbs_back_to_one():
    marked = np.zeros(80, bool)
    marked[40] = True
    s = eased_off(marked, 2.0)
    assert np.all(s[36:45] == 0.0)
    assert np.all(s[:20] > 0.999) and np.all(s[60:] > 0.999)
    assert np.all(np.diff(s[44:60]) >= -1e-12)        # monotone on the way back


def _jittered_talos(frames: int = 40):
    """Talos half-sitting, its joints zigzagging by 0.02 rad frame to frame on top of a slow
    sway of the base: the kind of tracked motion the filter is for."""
    ch = load_character("talos")
    model = ch.model
    q_ref = ch.q_ref
    rng = np.random.default_rng(1)
    pattern = rng.choice([-1.0, 1.0], size=model.nv)
    pattern[:6] = 0.0
    Q = []
    for k in range(frames):
        v = 0.02 * (-1.0) ** k * pattern
        v[1] = 0.02 * np.sin(k / frames * np.pi)
        Q.append(pin.integrate(model, q_ref, v))
    return ch, np.array(Q), q_ref


def _feet_holds(ch, q):
    model = ch.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    holds = []
    for name in ("left_foot", "right_foot"):
        sp = ch.effector(name)
        cols = tuple(model.joints[model.getJointId(j)].idx_v for j in sp.joints)
        holds.append(Hold(sp.frame_id, data.oMf[sp.frame_id].copy(), True, cols))
    return holds


def test_smoothed_frames_hold_the_feet_where_they_are_held():
    ch, Q, q_ref = _jittered_talos()
    model = ch.model
    data = model.createData()
    holds = _feet_holds(ch, q_ref)
    S = smooth_frames(model, Q, [holds] * len(Q), 2.0)
    for k in range(1, len(Q) - 1):
        pin.framesForwardKinematics(model, data, S[k])
        for h in holds:
            err = pin.log6(data.oMf[h.frame_id].inverse() * h.placement).vector
            assert np.linalg.norm(err) < 1e-6, (k, err)
    # the zigzag of the free joints (arms, head) is gone: frame-to-frame speed changes drop
    arms = [model.joints[model.getJointId(f"arm_left_{i}_joint")].idx_v for i in range(1, 5)]
    acc = lambda F: np.abs(np.diff(np.array([pin.difference(model, F[k], F[k + 1])
                                             for k in range(len(F) - 1)]), axis=0))[5:-5][:, arms]
    assert acc(S).max() < 0.05 * acc(Q).max()


def test_follow_com_puts_the_com_on_its_target_with_the_feet_held_and_the_fingers_and_head_still():
    from planner.wholebody.motion import _mobility
    from planner.wholebody.smoothing import follow_com

    ch = load_character("talos")
    model = ch.model
    q0 = ch.q_ref.copy()
    holds = _feet_holds(ch, q0)
    c0 = pin.centerOfMass(model, model.createData(), q0).copy()
    hand = ch.effector("left_hand").frame_id
    data0 = model.createData()
    pin.framesForwardKinematics(model, data0, q0)
    for shift in ([0.004, 0.0, 0.0], [0.0, -0.003, 0.001], [-0.002, 0.002, 0.0]):
        target = c0 + np.array(shift)
        q = follow_com(model, model.createData(), q0, target, holds, [hand], _mobility("talos"))
        data = model.createData()
        np.testing.assert_allclose(pin.centerOfMass(model, data, q), target, atol=1e-6)
        pin.framesForwardKinematics(model, data, q)
        for h in holds:
            assert np.linalg.norm(pin.log6(data.oMf[h.frame_id].inverse() * h.placement).vector) < 1e-6
        # the kept hand stays where it was (position), the grippers and the head do not move
        np.testing.assert_allclose(data.oMf[hand].translation, data0.oMf[hand].translation, atol=1e-6)
        for name in ("gripper_left_joint", "gripper_right_joint", "head_1_joint", "head_2_joint"):
            i = model.joints[model.getJointId(name)].idx_q
            assert q[i] == q0[i], name


def test_frames_whose_com_follows_a_smooth_curve_pass_the_independent_force_check():
    """A standing Talos whose tracked COM jitters by +-1.5 mm about a slow sway (the IK's
    frame-to-frame error): the finite-difference COM acceleration breaks eq (1) (checked by
    planner.bench.physics's own force LP); after _follow_com every frame passes."""
    from planner.bench.physics import check_move
    from planner.wholebody.motion import _mobility
    from planner.wholebody.smoothing import follow_com, low_pass

    ch = load_character("talos")
    model = ch.model
    q0 = ch.q_ref.copy()
    holds = _feet_holds(ch, q0)
    mob = _mobility("talos")
    c0 = pin.centerOfMass(model, model.createData(), q0).copy()
    n, dt = 60, 0.02
    t = np.arange(n) * dt
    sway = c0 + np.outer(np.sin(np.pi * t / t[-1]), [0.0, 0.01, 0.0])
    jitter = np.outer((-1.0) ** np.arange(n), [0.0015, 0.0, 0.0])
    jitter[0] = jitter[-1] = 0.0
    data = model.createData()
    Q = np.array([follow_com(model, data, q0, c, holds, [], mob) for c in sway + jitter])
    record = {"motion": {"times": t.tolist(), "q": Q.tolist(), "contacts": [["left_foot", "right_foot"]] * n}}
    before = check_move(record, "talos")
    assert not before.valid.all() and before.com_accel > 10.0
    C = np.array([pin.centerOfMass(model, data, q) for q in Q])
    targets = sway + low_pass(C - sway, 5.0)
    S = Q.copy()
    S[1:-1] = [follow_com(model, data, Q[k], targets[k], holds, [], mob) for k in range(1, n - 1)]
    after = check_move(dict(record, motion=dict(record["motion"], q=S.tolist())), "talos")
    assert after.valid.all() and after.com_accel < 1.0, (after.residual.max(), after.com_accel)


def test_projected_holds_keep_the_joints_within_their_limits_and_still_meet_the_hold():
    """An ankle 0.01 rad from its stop and a sole to turn by 0.05 rad: the plain
    minimum-norm steps (computed here, limits ignored) take the ankle past its stop, and
    clipping it afterwards would leave the sole off its target; the projection stops the
    ankle at its limit and meets the hold with the other joints."""
    from planner.wholebody.smoothing import project_holds

    ch = load_character("talos")
    model = ch.model
    roll = model.joints[model.getJointId("leg_left_6_joint")].idx_q
    upper = model.upperPositionLimit[roll]
    q0 = ch.q_ref.copy()
    q0[roll] = upper - 0.01
    left, right = _feet_holds(ch, q0)

    def plain(hold):  # Gauss-Newton on the held leg's own columns, no limits
        data, q = model.createData(), q0.copy()
        cols = list(hold.columns)
        for _ in range(8):
            pin.framesForwardKinematics(model, data, q)
            e = pin.log6(data.oMf[hold.frame_id].inverse() * hold.placement).vector
            J = pin.computeFrameJacobian(model, data, q, hold.frame_id, pin.LOCAL)[:, cols]
            dq = np.zeros(model.nv)
            dq[cols] = np.linalg.lstsq(J, e, rcond=None)[0]
            q = pin.integrate(model, q, dq)
        return q

    def rolled(angle):
        return left.placement * pin.SE3(pin.exp3(np.array([angle, 0.0, 0.0])), np.zeros(3))

    turned = [Hold(left.frame_id, rolled(s), True, left.columns) for s in (0.05, -0.05)]
    hold = next(h for h in turned if plain(h)[roll] > upper + 0.02)
    q = project_holds(model, model.createData(), q0, [hold, right], iterations=8)
    j0 = model.joints[1].idx_q + model.joints[1].nq
    assert np.all(q[j0:] >= model.lowerPositionLimit[j0:]) and np.all(q[j0:] <= model.upperPositionLimit[j0:])
    assert q[roll] == upper
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    for h in (hold, right):
        assert np.linalg.norm(pin.log6(data.oMf[h.frame_id].inverse() * h.placement).vector) < 1e-6
