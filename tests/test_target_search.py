"""Where the game looks for a target posture: dots beyond the sampled kinematic polytopes
(point-foot characters), a dot's second contact position, and the per-draw posture budget.
Physics checked with the independent force LP of tests/test_contact_planner.py and FK here."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner.centroidal.kinematics import phase_polytope
from planner.game import contact_planner as cp, engine as game, mat as matlib, turn
from tests.test_contact_planner import static_com_lp


@pytest.fixture(scope="module")
def hyq_to_move():
    """Seed 0 after Talos's first move: HyQ to move, every red dot outside its polytopes."""
    st = game.new_game(["talos", "hyq"], 0)
    st, _ = game.play_turn(st)
    assert st["players"][st["to_move"]]["character"] == "hyq"
    return st


def _placement_phases(ctx, effector, c):
    current = ctx.phase()
    swing = current.without(effector)
    nxt = swing.with_contact(cp.contact_at(ctx.character, effector, c.position, c.yaw, ctx.heading))
    return swing, nxt


def test_a_hyq_foot_reaches_a_dot_its_sampled_polytopes_reject(hyq_to_move):
    st = hyq_to_move
    ctx = turn.TurnContext.build(copy.deepcopy(st), st["to_move"])
    ch = ctx.character
    ranked = turn._candidates(ctx, "rf_foot", "red", None)
    free = [c for c in ranked if c.reason is None]
    assert free and all(c.beyond for c in free)
    for c in free:   # the polytopes' verdict, by forces: no static COM within them
        swing, nxt = _placement_phases(ctx, "rf_foot", c)
        K = phase_polytope("hyq", nxt)
        assert static_com_lp(nxt, ch.mass, K) is None or static_com_lp(swing, ch.mass, K) is None
    after, rec = game.play_turn(st, "rf_foot", free[0].dot)
    assert rec["outcome"] == "moved" and rec["dot"] == free[0].dot
    player = after["players"][st["to_move"]]
    q = np.asarray(player["q"], float)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, q)
    foot = data.oMf[ch.effector("rf_foot").frame_id].translation
    dot = next(d for d in st["mat"]["dots"] if d["id"] == free[0].dot)
    assert np.linalg.norm(foot[:2] - np.asarray(dot["position"])[:2]) <= st["mat"]["dot_radius"]
    assert abs(foot[2] - ch.effector("rf_foot").sphere_radius) < 2e-3   # on the mat, not in it
    com = pin.centerOfMass(ch.model, ch.model.createData(), q)
    stance = cp.phase_of(ch, player["placements"], ctx.heading)
    assert static_com_lp(stance, ch.mass, com=com) is not None   # its final COM held by forces


def test_talos_keeps_the_polytopes_verdict():
    st = game.new_game(["talos", "hyq"], 0)
    ctx = turn.TurnContext.build(copy.deepcopy(st), st["to_move"])
    assert not cp.beyond_polytopes(ctx.character)
    for colour in matlib.COLOURS:
        assert not any(c.beyond for c in turn._candidates(ctx, "left_foot", colour, None))


def test_a_draw_tries_second_positions_after_every_first_within_its_budget(hyq_to_move, monkeypatch):
    st = copy.deepcopy(hyq_to_move)
    st["options"]["max_candidates"] = 3
    ctx = turn.TurnContext.build(st, st["to_move"])
    calls = []

    def failing(ch, q, phase, *args, **kwargs):
        calls.append(phase.contacts[-1].translation.copy())
        return False, None, "no whole-body posture"

    monkeypatch.setattr(turn, "_solve_posture", failing)
    ranked = [c for c in turn._candidates(ctx, "rf_foot", "red", None) if c.reason is None]
    gen = turn.plan_targets(ctx, "rf_foot", "red")
    next(gen)
    assert list(gen) == []
    assert len(calls) == 3   # the budget: max_candidates postures per draw, second tries included
    dots = {d["id"]: np.asarray(d["position"], float) for d in st["mat"]["dots"]}
    firsts = [np.allclose(p[:2], c.position[:2]) for p, c in zip(calls, ranked)]
    assert all(firsts)   # every dot's first point (nearest the limb's home) before any centre
    ctx1 = turn.TurnContext.build(copy.deepcopy(hyq_to_move), st["to_move"])
    ctx1.options["max_candidates"] = 2
    one = list(turn._candidates(ctx1, "rf_foot", "red", ranked[0].dot))
    calls.clear()
    gen = turn.plan_targets(ctx1, "rf_foot", "red", ranked[0].dot)
    next(gen)
    list(gen)
    centre = dots[ranked[0].dot]
    assert len(calls) == 2 and np.allclose(calls[0][:2], one[0].position[:2])
    # the second try: the dot's centre (the contact point of a point foot, on the mat)
    assert np.allclose(calls[1][:2], centre[:2]) and np.linalg.norm(centre[:2] - one[0].position[:2]) > 1e-3


# Talos to move at seed 1, turn 12 (the state the game had there, stored): its left hand to
# red-3 stops 1.1 mm short, its thighs held at the IK's clearance from each other.
HELD_BACK_STATE = Path(__file__).parent / "data" / "talos_held_back.json"


def test_a_posture_held_back_by_a_body_is_found_again_with_the_moving_limb_unfolded():
    st = json.loads(HELD_BACK_STATE.read_text())
    ctx = turn.TurnContext.build(copy.deepcopy(st), st["to_move"])
    ch = ctx.character
    c = next(c for c in turn._candidates(ctx, "left_hand", "red", None) if c.dot == "red-3")
    swing, target = _placement_phases(ctx, "left_hand", c)
    q_now = np.asarray(ctx.player["q"], float)
    args = (ch, q_now, target, ctx.mat, ctx.options, ctx.other_pair)
    ok, _, why = turn._solve_posture(*args, scene=ctx.scene)
    assert not ok and "held back by" in why   # from where the body is: stuck against its legs
    ok, q, why = turn._solve_posture(*args, scene=ctx.scene, moving="left_hand")
    assert ok, why
    unfolded = turn.limb_at_reference(ch, q_now, "left_hand")
    moved = np.flatnonzero(unfolded != q_now)
    assert moved.size and all(
        any(ch.model.joints[ch.model.getJointId(n)].idx_q == i for n in ch.effector("left_hand").joints)
        for i in moved
    )   # the seed differs from the body only in the moving arm's joints
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, q)
    hand = ch.effector("left_hand")
    M = data.oMf[hand.frame_id]
    dot = np.asarray(next(d for d in st["mat"]["dots"] if d["id"] == "red-3")["position"], float)
    for p in hand.local_points:   # the hand's contact points on the dot, on the mat
        w = M.act(np.asarray(p, float))
        assert np.linalg.norm(w[:2] - dot[:2]) <= st["mat"]["dot_radius"] and abs(w[2]) < 2e-3
    com = pin.centerOfMass(ch.model, ch.model.createData(), q)
    assert static_com_lp(target, ch.mass, com=com) is not None   # held by contact forces
