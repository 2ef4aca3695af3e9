"""Physics of played moves, frame by frame, recomputed independently of the planner.

The checks use planner.bench.physics: whole-body COM of the recorded q by pinocchio, the
contacts where forward kinematics puts them, finite-difference accelerations and a force
LP of eq. (1) solved by scipy, none of it shared with planner.centroidal.equilibrium or
planner.centroidal.validation (the code under test).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planner.bench.physics import check_move, contact_points, force_residual
from planner.centroidal.contacts import Phase, surface_contact
from planner.centroidal.equilibrium import support_region
from planner.centroidal.kinematics import phase_polytope, reference_phase
from planner.centroidal.polytopes import Polytope
from planner.centroidal.transition import deep_transition
from planner.centroidal.validation import validate_motion
from planner.characters import load_character
from planner.game import turn
from tests.games import played_moves


def seeded_game(players: tuple[str, str], seed: int, turns: int):
    return played_moves(players, seed, turns)


def _static_residual(ch, q, effectors) -> float:
    data = ch.model.createData()
    com = pin.centerOfMass(ch.model, data, np.asarray(q, float))
    pin.framesForwardKinematics(ch.model, data, np.asarray(q, float))
    pts, mus = contact_points(ch, data, effectors)
    return force_residual(pts, mus, com, np.zeros(3), ch.mass)


@pytest.mark.parametrize("players", [("talos", "hyq"), ("anymal", "hyq")])
def test_played_moves_keep_the_whole_body_com_over_its_contacts_on_every_frame(players):
    records = seeded_game(players, 1, 8)
    assert len(records) >= 6
    frames = swing = valid = swing_valid = 0
    for rec in records:
        ch = load_character(rec["character"])
        m = rec["motion"]
        c = check_move(rec, rec["character"])
        # a frame out of dynamic balance is never one whose COM is off its support
        # statically as well (the COM curve keeps a margin; only accelerations may break eq (1))
        for k in np.flatnonzero(~c.valid):
            assert _static_residual(ch, m["q"][k], m["contacts"][k]) <= 1e-6, (rec["turn"], k)
        frames += c.valid.size
        valid += int(c.valid.sum())
        swing += int(c.swing.sum())
        swing_valid += int(c.valid[c.swing].sum())
        # the record reports its own frame check; it agrees with the independent one
        assert abs(rec["validation"]["frames_valid"] - c.valid.mean()) <= 0.03
    assert swing > 0
    assert valid / frames >= 0.98
    assert swing_valid / swing >= 0.97


def _swing_record():
    for rec in seeded_game(("talos", "hyq"), 1, 8):
        if rec["character"] == "hyq" and any(len(c) == 3 for c in rec["motion"]["contacts"]):
            return rec
    raise AssertionError("no HyQ swing in the seeded game")


def _phases(rec):
    ch = load_character(rec["character"])
    out = []
    for ph in rec["phases"]:
        contacts = []
        for c in ph:
            spec = ch.effector(c["effector"])
            R, t = np.array(c["rotation"]), np.array(c["translation"])
            local = (np.array(c["points"]) - t) @ R
            contacts.append(type(surface_contact(spec.name, R, t, 0.1, 0.1, 0.5))(
                spec.name, R, t, local, c["friction"]))
        out.append(Phase(tuple(contacts)))
    return out


def test_a_com_pushed_out_of_the_support_during_the_swing_fails_both_checks():
    rec = _swing_record()
    ch = load_character(rec["character"])
    m = rec["motion"]
    times, coms = np.array(m["times"]), np.array(m["com"])
    swing = np.array([len(c) == 3 for c in m["contacts"]])
    pushed = coms.copy()
    # 40 cm sideways, eased in and out so that the acceleration stays moderate
    k = np.flatnonzero(swing)
    w = np.sin(np.linspace(0.0, np.pi, k.size)) ** 2
    pushed[k, 1] += 0.4 * w
    good = validate_motion(times, coms, m["contacts"], _phases(rec), ch.mass)
    bad = validate_motion(times, pushed, m["contacts"], _phases(rec), ch.mass)
    assert good.valid[swing].all()
    assert not bad.valid[swing].all()
    assert turn._balance_fault(bad, bad.summary()) is not None
    assert turn._balance_fault(good, good.summary()) is None
    # the independent force LP on the same pushed COM, contacts from forward kinematics
    data = ch.model.createData()
    worst = 0.0
    for j in k[w > 0.5]:
        pin.framesForwardKinematics(ch.model, data, np.array(m["q"][j]))
        pts, mus = contact_points(ch, data, m["contacts"][j])
        worst = max(worst, force_residual(pts, mus, pushed[j], np.zeros(3), ch.mass))
    assert worst > 1e-3


def _one_foot_phase():
    ph = reference_phase("talos")
    return ph.without("right_foot")


def _static_at(phase, p, mass) -> bool:
    pts = phase.points()
    mus = np.full(len(pts), phase.contacts[0].friction)
    return force_residual(pts, mus, p, np.zeros(3), mass) <= 1e-7


@pytest.mark.parametrize("margin", [0.02, 0.03])
def test_transition_point_keeps_its_com_margin_inside_the_static_region(margin):
    ch = load_character("talos")
    phase = _one_foot_phase()
    region = support_region(phase, ch.mass)
    K = phase_polytope("talos", reference_phase("talos"))
    data = ch.model.createData()
    c0 = pin.centerOfMass(ch.model, data, ch.q_ref)
    t = deep_transition(region, K, c0, margin)
    assert t.depth >= margin - 1e-6
    # independently: the COM can move `margin` in any horizontal direction and stay
    # statically balanced (the force LP), and not 1 cm further in every one
    dirs = [np.array([np.cos(a), np.sin(a), 0.0]) for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)]
    assert all(_static_at(phase, t.point + (margin - 1e-4) * d, ch.mass) for d in dirs)
    assert not all(_static_at(phase, t.point + (t.depth + 0.01) * d, ch.mass) for d in dirs)
    assert K.violation(t.point) <= 1e-6


def test_transition_point_takes_the_deepest_reachable_point_when_the_margin_is_out_of_reach():
    ch = load_character("talos")
    phase = _one_foot_phase()
    region = support_region(phase, ch.mass)
    # a kinematic set that only reaches 1 cm into the foot's support region
    foot = phase.contacts[0].translation
    x_edge = float(np.max(phase.points()[:, 0]))
    A = np.array([[-1.0, 0.0, 0.0]])
    b = np.array([-(x_edge - 0.01)])
    K = Polytope(np.vstack([A, np.eye(3), -np.eye(3)]),
                 np.concatenate([b, foot + 1.0, -(foot - 1.0)]))
    t = deep_transition(region, K, foot + np.array([0.5, 0.0, 0.9]), 0.03)
    # the deepest point of the strip is 1 cm from the sole's front edge (it is 6.5 cm
    # from the others); a hair of it is given up for the shrunk region's interior
    assert 0.0095 <= t.depth <= 0.01 + 1e-6
    assert K.violation(t.point) <= 1e-6
    assert _static_at(phase, t.point, ch.mass)


def test_a_2pac_curve_leaving_the_polytopes_gives_way_to_the_quasi_static_detour(monkeypatch):
    """turn.com_curve: when 2PAC's control points leave the kinematic polytopes (seen on
    HyQ in the bench games: six draws of one turn), the move takes the detour of section 5.2
    instead of failing; the detour is checked here sample by sample with the bench's own
    force LP and the contacts active at each sample."""
    from planner.centroidal import trajectory
    from planner.centroidal.trajectory import Timing

    ch = load_character("hyq")
    p1 = reference_phase("hyq")
    foot = p1.contact("rf_foot")
    step = p1.without("rf_foot").with_contact(_moved_contact(foot, [0.06, 0.0, 0.0]))
    phases = [p1, p1.without("rf_foot"), step]
    K = [phase_polytope("hyq", p) for p in phases]
    data = ch.model.createData()
    c0 = pin.centerOfMass(ch.model, data, ch.q_ref).copy()
    goal = c0 + np.array([0.02, 0.0, 0.0])
    K[0] = turn._containing(K[0], c0)
    K[-1] = turn._containing(K[-1], goal)
    plan = trajectory.plan

    def outside(*args, **kwargs):
        if kwargs.get("mode") == "2pac":
            raise trajectory.OutsidePolytope("2PAC control point outside the window's kinematic polytope")
        return plan(*args, **kwargs)

    monkeypatch.setattr(trajectory, "plan", outside)
    curve, val, why = turn.com_curve(ch, phases, c0, K, [None, None, goal], Timing(), "rf_foot", ch.q_ref)

    assert why is None and curve is not None and curve.mode == "quasi_static"
    assert np.allclose(curve.position(0.0), c0) and np.allclose(curve.position(curve.duration), goal)
    starts = np.concatenate([[0.0], np.asarray(curve.switch_times, float), [np.inf]])
    for t in np.linspace(0.0, curve.duration, 60):
        phase = phases[int(np.searchsorted(starts, t, side="right") - 1)]
        pts = np.vstack([c.points for c in phase.contacts])
        mus = np.full(len(pts), min(c.friction for c in phase.contacts))
        assert force_residual(pts, mus, curve.position(t), curve.acceleration(t), ch.mass) < 1e-6, t


def _moved_contact(contact, offset):
    """The contact moved by `offset` (m) in the world."""
    import dataclasses

    moved = np.asarray(contact.translation, float) + np.asarray(offset, float)
    return dataclasses.replace(contact, translation=moved)
