"""Smooth whole-body motion: played moves keep joint speeds, joint accelerations and the COM
acceleration bounded, and free limbs hold their posture.

The figures are recomputed from the move records alone by planner.bench.physics.check_move
(pinocchio COM of the recorded q, finite differences over the frame times), which shares
no code with the IK that bounds them.
"""
from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest

from planner.bench.physics import check_move
from planner.characters import load_character
from planner.wholebody.collision import CollisionScene
from planner.wholebody.ik import Kinematics, joint_bounds
from tests.games import played_moves

SPEED_SHARE = 0.9        # of the URDF velocity limits
JOINT_ACCEL = 40.0       # rad/s^2: 0.8 rad/s from one 50 Hz frame to the next
COM_ACCEL = 5.0          # m/s^2
TURNS = 8
# Targets not met yet on every game. Strict: a pass is news.
TARGET = pytest.mark.xfail(strict=True, reason="not met yet (see the closing note of the physics issue)")


@functools.cache
def _checked(players, seed):
    recs = played_moves(players, seed, TURNS)
    assert recs, "no move was played"
    return [(r, check_move(r, r["character"])) for r in recs]


GAMES = [(("talos", "hyq"), 1), (("anymal", "hyq"), 1)]
IDS = ["talos-hyq", "anymal-hyq"]


@pytest.fixture(scope="module", params=GAMES, ids=IDS)
def checked(request):
    return _checked(*request.param)


def test_played_joint_speeds_stay_within_90_percent_of_the_urdf_limits(checked):
    worst = max(c.joint_speed_ratio for _, c in checked)
    assert worst <= SPEED_SHARE + 1e-6, worst


# Met since the frames are slowed down around the jolts (planner/wholebody/retiming.py): before, the
# ANYmal-HyQ game had a short swing whose knee changed speed by more than the bound within
# one frame, and the Talos-HyQ game a free elbow at 40.5 rad/s^2 over four frames.
@pytest.mark.parametrize("game", GAMES, ids=IDS)
def test_played_joint_accelerations_stay_under_40_rad_s2(game):
    worst = max(c.joint_accel for _, c in _checked(*game))
    assert worst <= JOINT_ACCEL + 1e-6, worst


# The bench's HyQ move of seed 3, turn 25 (97.5 rad/s^2) kept its tracked frames: a
# resampled frame pushed out of a collision alone jumped away from its neighbours and the
# retimed motion was rejected for it, until its neighbours took a share of the correction
# (planner.wholebody.motion._spread_repairs). About a minute: the game is played up to that turn.
@pytest.mark.slow
def test_the_bench_game_whose_retimed_frame_needed_a_collision_repair_keeps_its_bounds():
    checked = [(r, check_move(r, r["character"])) for r in played_moves(("talos", "hyq"), 3, 26)]
    assert len(checked) == 26 and checked[-1][0]["character"] == "hyq"
    for rec, c in checked:
        assert c.joint_accel <= JOINT_ACCEL + 1e-6, (rec["turn"], c.joint_accel)
        assert c.valid.all() and c.com_accel <= COM_ACCEL, (rec["turn"], c.com_accel)
        assert c.penetration.max() <= 2e-3 and c.joint_speed_ratio <= SPEED_SHARE + 1e-6


def test_played_com_accelerations_stay_under_5_m_s2_for_the_quadrupeds():
    worst = max(c.com_accel for _, c in _checked(("anymal", "hyq"), 1))
    assert worst <= COM_ACCEL, worst


# The touch-down of a right foot that lagged its swing curve snapped the COM (23.7 m/s^2 on
# two frames) until moves with a frame out of dynamic balance were no longer played.
def test_played_com_accelerations_stay_under_5_m_s2_for_talos_too():
    worst = max(c.com_accel for _, c in _checked(("talos", "hyq"), 1))
    assert worst <= COM_ACCEL, worst


@TARGET
def test_a_free_talos_hand_is_never_raised_above_the_base_unless_it_was_there():
    ch = load_character("talos")
    model, data = ch.model, ch.model.createData()
    for rec in played_moves(("talos", "hyq"), 1, TURNS):
        if rec["character"] != "talos":
            continue
        Q = np.asarray(rec["motion"]["q"])
        for e in ("left_hand", "right_hand"):
            fid = ch.effector(e).frame_id
            heights = []
            for q, active in zip(Q, rec["motion"]["contacts"]):
                if e in active:
                    continue
                pin.framesForwardKinematics(model, data, q)
                heights.append(data.oMf[fid].translation[2] - q[2])
            if heights:
                # a hand in the air rises at most 10 cm above where it started the move
                # (and never overhead: the base is at the hip)
                assert max(heights) <= max(heights[0], 0.0) + 0.1, (e, heights[0], max(heights))


def test_joint_bounds_keep_a_frame_within_the_acceleration_of_the_last_and_brake_before_limits():
    kin = Kinematics(CollisionScene("talos"))
    q = load_character("talos").q_ref.copy()
    x = kin.lim_x
    previous = np.zeros(kin.n)
    previous[x] = 0.01
    lb, ub = joint_bounds(kin, q, None, 1e-4, velocity=kin.vmax * 0.02, previous=previous,
                          accel=0.004)
    inside = (kin.upper - q[kin.lim_q] > 0.1) & (q[kin.lim_q] - kin.lower > 0.1)
    assert np.all(ub[x][inside] <= 0.014 + 1e-12) and np.all(lb[x][inside] >= 0.006 - 1e-12)
    # a joint driven toward its upper limit as fast as the bounds allow slows down in
    # time: it stops at the limit without ever changing speed by more than the bound
    j = int(np.flatnonzero(inside)[0])
    qk = q.copy()
    qk[kin.lim_q[j]] = kin.upper[j] - 0.1
    prev = previous.copy()
    for _ in range(200):
        lb, ub = joint_bounds(kin, qk, None, 1e-4, velocity=kin.vmax * 0.02, previous=prev,
                              accel=0.004)
        d = ub[x[j]]
        assert abs(d - prev[x[j]]) <= 0.004 + 1e-12
        qk[kin.lim_q[j]] += d
        prev = np.zeros(kin.n)
        prev[x[j]] = d
    assert kin.upper[j] - 1e-4 - 1e-9 <= qk[kin.lim_q[j]] <= kin.upper[j]
