"""The per-frame IK at a fraction of the playback rate (planner.wholebody.motion._upsampled,
_resampled): the frames in between are checked against the path they interpolate, the
contacts by forward kinematics and the speeds by finite differences, all recomputed here."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from planner.wholebody import motion
from planner.wholebody.collision import body_displacements
from planner.wholebody.settings import DRIFT_TOLERANCE
from planner.wholebody.smoothing import project_holds
from tests.helpers import standing_frames

DT_IK = 0.04      # 25 frames per second
AMPLITUDE, PERIOD = 0.02, 1.0


def _base_x(t):
    return AMPLITUDE * math.sin(2.0 * math.pi * t / PERIOD)


def _swaying(ch, frames, t):
    """HyQ's reference posture with its base `_base_x(t)` forward, the feet held."""
    data = ch.model.createData()
    q = pin.integrate(ch.model, ch.q_ref, np.r_[_base_x(t), np.zeros(ch.model.nv - 1)])
    return project_holds(ch.model, data, q, frames.holds[0], iterations=20)


def _differences(model, A, B):
    return np.array([pin.difference(model, a, pin.normalize(model, b)) for a, b in zip(A, B)])


def _feet_error(ch, frames, q):
    """Largest distance (m) of a held contact point from where it is held."""
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, q)
    worst = 0.0
    for spec, c in frames.contacts[0]:
        pts = spec.contact_points(data.oMf[spec.frame_id])
        worst = max(worst, float(np.max(np.linalg.norm(pts - c.points, axis=1))))
    return worst


def test_frames_between_the_tracked_ones_follow_the_path_with_the_feet_held():
    n = 26
    ch, scene, kin, settings, frames = standing_frames("hyq", n, DT_IK)
    Q = np.array([_swaying(ch, frames, t) for t in frames.times])
    figures = [motion._frame_figures(scene, kin, q, frames, k) for k, q in enumerate(Q)]
    up = motion._upsampled(scene, kin, settings, Q, figures, frames, frames.times,
                           lambda t: np.zeros(3), 2, 0.9)
    assert len(up.times) == 2 * n - 1
    assert np.allclose(np.diff(up.times), DT_IK / 2)
    # the tracked frames are played as they are
    assert np.array_equal(up.Q[::2], Q)
    mid = up.Q[1::2]
    # the frames in between on the sway, as the tracked frames would be there (cubic: well
    # within the chord's error)
    path = np.array([_swaying(ch, frames, t) for t in up.times[1::2]])
    cubic = np.abs(_differences(ch.model, mid, path)).max(axis=1)
    chord = np.abs(_differences(ch.model, 0.5 * (Q[:-1] + Q[1:]), path)).max(axis=1)
    assert chord.max() > 1e-4
    assert cubic.max() < 0.1 * chord.max(), (cubic.max(), chord.max())
    # every foot where it is held, and the figures those of the new frames
    for k, q in enumerate(up.Q):
        assert _feet_error(ch, frames, q) <= DRIFT_TOLERANCE
        assert np.allclose(up.figures[k].com, pin.centerOfMass(ch.model, ch.model.createData(), q))


def _speed_peak(model, Q, dt):
    """Largest joint speed between consecutive frames, as a share of the URDF limits."""
    V = np.array([pin.difference(model, Q[k], Q[k + 1]) for k in range(len(Q) - 1)])[:, 6:] / dt
    return float(np.max(np.abs(V) / model.velocityLimit[6:]))


def test_a_joint_braking_after_a_fast_segment_is_not_interpolated_faster_than_the_cap():
    # one joint at 0.85 of its limit for two segments, then at rest: the cubic through
    # those frames runs an eighth faster than its chord in the segment where it brakes
    ch, scene, kin, settings, frames = standing_frames("hyq", 6, DT_IK)
    model = ch.model
    j = 6 + 2                                   # a joint's velocity index (HyQ: a knee)
    step = 0.85 * model.velocityLimit[j] * DT_IK
    Q = np.tile(ch.q_ref, (6, 1))
    for k, moves in enumerate([0, 1, 1, 0, 0], start=1):
        Q[k] = pin.integrate(model, Q[k - 1], np.eye(model.nv)[j] * step * moves)
    T = frames.times
    times = np.linspace(0.0, T[-1], 2 * len(T) - 1)
    seg = np.minimum(np.arange(len(times)) // 2, len(T) - 2)
    u = (np.arange(len(times)) - 2 * seg) / 2.0
    holds = [[]] * len(times)
    free = motion._resampled(kin, Q, T, seg, u, holds, speed_cap=math.inf)
    capped = motion._resampled(kin, Q, T, seg, u, holds, speed_cap=0.9)
    assert _speed_peak(model, free, DT_IK / 2) > 0.9
    assert _speed_peak(model, capped, DT_IK / 2) <= 0.85 + 1e-9
    # the segments that were not too fast keep their cubic
    slow = np.flatnonzero(seg < 1)
    assert np.array_equal(capped[slow], free[slow])


def test_frames_too_fast_or_a_com_jolt_send_the_motion_back_to_full_rate_tracking():
    # motion._rough, the check that makes generate_motion track a move again at the full
    # rate: speeds against the URDF limits and the COM's finite-difference acceleration,
    # here on frames built to sit either side of each bound
    import types

    from planner.centroidal.settings import ACCELERATION
    from planner.characters import load_character

    ch = load_character("hyq")
    model = ch.model
    n, dt, j = 12, 0.02, 6 + 2
    times = np.arange(n) * dt
    still = np.zeros((n, 3))

    def frames(share):
        Q = np.tile(ch.q_ref, (n, 1))
        for k in range(1, n):
            Q[k] = pin.integrate(model, Q[k - 1], np.eye(model.nv)[j] * share * model.velocityLimit[j] * dt)
        return Q
    for share, rough in ((0.89, False), (0.91, True)):
        m = types.SimpleNamespace(q=frames(share), times=times, com=still)
        assert motion._rough(ch, m, 0.9) == rough, share
    for jolt, rough in ((0.95, False), (1.05, True)):
        C = still.copy()
        C[6, 0] = -0.5 * jolt * ACCELERATION * dt ** 2     # second difference: jolt x bound
        m = types.SimpleNamespace(q=np.tile(ch.q_ref, (n, 1)), times=times, com=C)
        assert motion._rough(ch, m, 0.9) == rough, jolt


def test_reused_distances_never_judge_a_frame_the_exact_ones_would_pass():
    """A frame close to one with known figures reuses its distances, lowered by how far the
    bodies moved: valid lower bounds. Where such a bound would read as a collision, a
    strict reuse queries the exact distances instead, so that no frame is failed by a bound."""
    ch, scene, kin, settings, frames = standing_frames("hyq", 3, DT_IK)
    q0 = _swaying(ch, frames, 0.0)
    exact = motion._frame_figures(scene, kin, q0, frames, 0)
    q1 = pin.integrate(ch.model, q0, np.r_[1e-4, np.zeros(ch.model.nv - 1)])   # 0.1 mm
    truth = motion._frame_figures(scene, kin, q1, frames, 0)
    reused = motion._frame_figures(scene, kin, q1, frames, 0, exact)
    assert reused.dist_self <= truth.dist_self and reused.dist_mat <= truth.dist_mat + 1e-12
    assert reused.dist_self >= exact.dist_self - 2 * motion.REUSE_DISTANCE
    # the same frame next to figures whose distances are at contact (and no per-pair bounds
    # left to lower): the bound goes below the collision tolerance, the exact distances do not
    touching = dataclasses.replace(exact, dist_self=0.0, dist_mat=0.0, dist_other=0.0, coherence=None)
    loose = motion._frame_figures(scene, kin, q1, frames, 0, touching)
    strict = motion._frame_figures(scene, kin, q1, frames, 0, touching, strict=True)
    assert loose.min_distance < -motion.PENETRATION_TOLERANCE
    assert abs(strict.dist_self - truth.dist_self) < 1e-9 and truth.dist_self > 0.0
    assert strict.min_distance > 0.0


def test_a_frame_further_away_reuses_distances_only_while_no_pair_can_be_within_the_margin():
    """Beyond REUSE_DISTANCE a frame reuses a nearby frame's distances only where, lowered by
    the motion, they all stay above the query's margin (what a query would find, its self
    distance then a bound); otherwise it is queried."""
    ch, scene, kin, settings, frames = standing_frames("hyq", 3, DT_IK)
    q0 = _swaying(ch, frames, 0.0)
    exact = motion._frame_figures(scene, kin, q0, frames, 0)
    q1 = pin.integrate(ch.model, q0, np.r_[5e-3, np.zeros(ch.model.nv - 1)])   # 5 mm
    truth = motion._frame_figures(scene, kin, q1, frames, 0)
    moved = float(body_displacements(scene, exact.poses, truth.poses).max())
    assert moved > motion.REUSE_DISTANCE
    assert min(exact.dist_self - 2 * moved, exact.dist_mat - moved) > motion.FIGURE_MARGIN
    reused = motion._frame_figures(scene, kin, q1, frames, 0, exact, strict=True)
    assert not reused.exact_self and reused.dist_self == pytest.approx(exact.dist_self - 2 * moved)
    assert reused.dist_self <= truth.dist_self and reused.dist_mat <= truth.dist_mat + 1e-12
    # the nearby frame's self distance just short of keeping the margin, and no per-pair
    # bounds of its own: a query
    short = dataclasses.replace(exact, dist_self=motion.FIGURE_MARGIN + 2 * moved - 1e-6, coherence=None)
    queried = motion._frame_figures(scene, kin, q1, frames, 0, short)
    assert queried.exact_self and queried.dist_self == pytest.approx(truth.dist_self, abs=1e-12)
    # with its query's per-pair bounds, each pair lowered by its own bodies' motion keeps the
    # margin: a bound, not a query, and still under the exact distance
    seeded = dataclasses.replace(short, coherence=exact.coherence)
    paired = motion._frame_figures(scene, kin, q1, frames, 0, seeded)
    assert not paired.exact_self and motion.FIGURE_MARGIN <= paired.dist_self <= truth.dist_self
