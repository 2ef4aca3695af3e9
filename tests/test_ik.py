"""Target postures and per-frame IK, checked with forward kinematics and coal in the test."""
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from planner.centroidal.contacts import Phase, point_contact, surface_contact
from planner.centroidal.polytopes import Polytope
from planner.characters import load_character
from planner.wholebody import ik as ik_module
from planner.wholebody.collision import KINDS, OBSTACLE, SELF, CollisionScene
from planner.wholebody.ik import Kinematics, solve_posture, solve_step
from planner.wholebody.settings import IKSettings
from tests.helpers import MAT, com_of, dist, world_bodies


def fk(ch, q):
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, q)
    return data


def flat_reference_phase(ch):
    """The reference stance's contacts built here, not by the planner's effector_contact: each
    effector's placement at q_ref dropped onto the mat plane, turned by its yaw only."""
    data = fk(ch, ch.q_ref)
    contacts = []
    for e in ch.reference_contacts:
        spec = ch.effector(e)
        M = data.oMf[spec.frame_id]
        R = np.eye(3)
        yaw = np.arctan2(M.rotation[1, 0], M.rotation[0, 0])
        R[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        t = M.translation.copy()
        t[2] = 0.0
        if spec.is_surface:
            contacts.append(surface_contact(e, R, t, *spec.half_size, spec.friction))
        else:
            contacts.append(point_contact(e, R, t, spec.friction))
    return Phase(tuple(contacts))


def min_distance_to(ch, q, geometry, placement, skip=()):
    return min(dist(g, M, geometry, placement)
               for n, g, M in world_bodies(ch, q) if n not in skip)


def min_self_distance(ch, q):
    data = ch.model.createData()
    gdata = pin.GeometryData(ch.collision_model)
    pin.computeDistances(ch.model, data, ch.collision_model, gdata, q)
    return min(r.min_distance for r in gdata.distanceResults)


def min_between(ch_a, qa, ch_b, qb):
    others = world_bodies(ch_b, qb)
    return min(dist(g, M, g2, M2)
               for _, g, M in world_bodies(ch_a, qa) for _, g2, M2 in others)


def contact_points_error(ch, q, contact):
    spec = ch.effector(contact.effector)
    M = fk(ch, q).oMf[spec.frame_id]
    pts = spec.contact_points(M)
    return np.max(np.linalg.norm(pts - contact.points, axis=1))


def within_limits(ch, q):
    lo, hi = ch.model.lowerPositionLimit[7:], ch.model.upperPositionLimit[7:]
    return np.all(q[7:] >= lo - 1e-9) and np.all(q[7:] <= hi + 1e-9)


def contact_bodies(ch, phase):
    return {b for e in phase.effectors for b in ch.effector(e).bodies}


def test_hyq_steps_a_foot_forward_with_its_com_on_target():
    ch = load_character("hyq")
    phase = flat_reference_phase(ch)
    c = phase.contact("lf_foot")
    target = phase.with_contact(point_contact("lf_foot", c.rotation, c.translation + [0.12, 0.03, 0.0], 0.6))
    com_goal = com_of(ch, ch.q_ref) + [0.04, -0.02, -0.03]
    res = solve_posture("hyq", ch.q_ref, target, com_target=com_goal, obstacles=[MAT])
    assert res.ok, res.reason
    for contact in target.contacts:
        assert contact_points_error(ch, res.q, contact) < 1e-3
    assert np.linalg.norm(com_of(ch, res.q) - com_goal) < 2e-3
    assert within_limits(ch, res.q)
    assert min_distance_to(ch, res.q, MAT.geometry, MAT.placement, contact_bodies(ch, target)) >= 0.0
    assert min_self_distance(ch, res.q) >= 0.0


def test_talos_puts_a_hand_flat_on_the_mat():
    ch = load_character("talos")
    phase = flat_reference_phase(ch)
    hand = surface_contact("left_hand", np.eye(3), [0.45, 0.25, 0.0], 0.035, 0.05, 0.6)
    target = phase.with_contact(hand)
    com_goal = np.array([0.1, 0.05, 0.65])
    res = solve_posture("talos", ch.q_ref, target, com_target=com_goal, obstacles=[MAT])
    assert res.ok, res.reason
    for contact in target.contacts:
        assert contact_points_error(ch, res.q, contact) < 1e-3   # 4 corners: flat and placed
    M = fk(ch, res.q).oMf[ch.effector("left_hand").frame_id]
    assert M.rotation[:, 2] @ [0, 0, 1] > np.cos(np.radians(0.5))
    assert np.linalg.norm(com_of(ch, res.q) - com_goal) < 2e-3
    assert within_limits(ch, res.q)
    assert min_distance_to(ch, res.q, MAT.geometry, MAT.placement, contact_bodies(ch, target)) >= 0.0
    assert min_self_distance(ch, res.q) >= 0.0


def test_unreachable_contact_fails_with_a_reason_naming_the_effector():
    ch = load_character("talos")
    phase = flat_reference_phase(ch)
    c = phase.contact("right_foot")
    far = phase.with_contact(surface_contact("right_foot", c.rotation, c.translation + [1.5, 0.0, 0.0],
                                             0.1, 0.065, 0.6))
    res = solve_posture("talos", ch.q_ref, far, com_target=com_of(ch, ch.q_ref), obstacles=[MAT])
    assert not res.ok
    assert "right_foot" in res.reason
    assert res.seconds < 1.0


def test_com_region_is_respected():
    ch = load_character("hyq")
    phase = flat_reference_phase(ch)
    # COM x must be >= 0.12: a half-space in the horizontal plane (2 columns)
    region = Polytope(np.array([[-1.0, 0.0]]), np.array([-0.12]))
    res = solve_posture("hyq", ch.q_ref, phase, com_polytope=region, obstacles=[MAT])
    assert res.ok, res.reason
    assert com_of(ch, res.q)[0] >= 0.12 - 1e-4
    for contact in phase.contacts:
        assert contact_points_error(ch, res.q, contact) < 1e-3


def test_lifted_foot_clears_the_mat():
    ch = load_character("hyq")
    phase = flat_reference_phase(ch)
    rest = phase.without("lf_foot")
    com_goal = com_of(ch, ch.q_ref) + [-0.08, -0.08, 0.0]
    res = solve_posture("hyq", ch.q_ref, rest, com_target=com_goal, obstacles=[MAT], lift="lf_foot")
    assert res.ok, res.reason
    lifted = set(ch.effector("lf_foot").bodies)
    clearance = min(dist(g, M, MAT.geometry, MAT.placement)
                    for n, g, M in world_bodies(ch, res.q) if n in lifted)
    assert clearance >= 0.05 - 1e-3


def test_posture_keeps_clear_of_the_other_character():
    talos, hyq = load_character("talos"), load_character("hyq")
    q_hyq = hyq.q_ref.copy()
    q_hyq[0] = 0.85          # HyQ's hind legs 48 cm in front of Talos, its trunk's end 35 cm
    phase = flat_reference_phase(talos)
    com_goal = com_of(talos, talos.q_ref) + [0.05, 0.0, -0.1]
    res = solve_posture("talos", talos.q_ref, phase, com_target=com_goal, obstacles=[MAT],
                        other=("hyq", q_hyq))
    assert res.ok, res.reason
    assert min_between(talos, res.q, hyq, q_hyq) >= 0.0
    assert res.distances["other"] == pytest.approx(min_between(talos, res.q, hyq, q_hyq), abs=1e-6)
    # a posture that would have to go through HyQ is refused, not returned as if valid
    c = phase.contact("right_foot")
    into = phase.with_contact(surface_contact("right_foot", c.rotation, [0.38, -0.32, 0.0], 0.1, 0.065, 0.6))
    res2 = solve_posture("talos", talos.q_ref, into, com_target=com_goal, obstacles=[MAT],
                         other=("hyq", q_hyq))
    if res2.ok:
        assert min_between(talos, res2.q, hyq, q_hyq) >= 0.0
    else:
        assert res2.reason


def test_the_search_without_the_other_character_runs_only_when_it_was_in_the_way(monkeypatch):
    # a failed first pass gets a pass without the other character, then one with it from
    # there; a first pass that never came within its margin of it was that pass already, and
    # searching on from where it ended is worth it only near its contacts (RETRY_REACH)
    passes = []
    real = ik_module._posture_pass

    def spy(pb, q, kinds, end):
        out = real(pb, q, kinds, end)
        passes.append(tuple(kinds))
        return out

    monkeypatch.setattr(ik_module, "_posture_pass", spy)
    talos, hyq = load_character("talos"), load_character("hyq")
    phase = flat_reference_phase(talos)
    com_goal = com_of(talos, talos.q_ref) + [0.05, 0.0, -0.1]
    c = phase.contact("right_foot")
    for x_hyq, foot, expected in (
        (0.85, [0.38, -0.32, 0.0], [KINDS, (SELF, OBSTACLE), KINDS]),  # into HyQ's hind legs
        (3.0, [1.5, -0.1, 0.0], [KINDS]),  # out of reach, HyQ 3 m away: no second pass
    ):
        q_hyq = hyq.q_ref.copy()
        q_hyq[0] = x_hyq
        target = phase.with_contact(surface_contact("right_foot", c.rotation, foot, 0.1, 0.065, 0.6))
        passes.clear()
        res = solve_posture("talos", talos.q_ref, target, com_target=com_goal, obstacles=[MAT],
                            other=("hyq", q_hyq))
        assert not res.ok and passes == expected, (res.reason, passes)
    # the offline exhaustive search keeps searching on (give_up_early off)
    passes.clear()
    res = solve_posture("talos", talos.q_ref, target, com_target=com_goal, obstacles=[MAT],
                        other=("hyq", q_hyq), give_up_early=False)
    assert not res.ok and passes == [KINDS, KINDS], (res.reason, passes)


def test_bad_inputs_are_clear_errors():
    ch = load_character("hyq")
    phase = flat_reference_phase(ch)
    with pytest.raises(ValueError, match="q_init"):
        solve_posture("hyq", np.zeros(5), phase)
    with pytest.raises(ValueError, match="com_target"):
        solve_posture("hyq", ch.q_ref, phase, com_target=[0.0, np.nan, 0.5])
    with pytest.raises(KeyError, match="no effector"):
        solve_posture("hyq", ch.q_ref, phase.without("lf_foot"), lift="tail")


def test_a_limb_near_the_mat_holds_its_path_against_the_com_with_the_touch_weight():
    """Per-frame IK steps where the COM target and a lifted foot's target pull apart (the foot
    asks the base forward, the COM backward): in the touch zone its weight (w_effector_touch)
    keeps the foot on its path, away from it the COM wins. Checked by forward kinematics."""
    ch = load_character("hyq")
    phase = flat_reference_phase(ch)
    swing = phase.effectors[0]
    stance = [(ch.effector(c.effector), c) for c in phase.contacts if c.effector != swing]
    spec = ch.effector(swing)
    goal = pin.SE3(fk(ch, ch.q_ref).oMf[spec.frame_id])
    goal.translation = goal.translation + np.array([0.6, 0.0, 0.05])
    com_goal = com_of(ch, ch.q_ref) - np.array([0.15, 0.0, 0.0])
    settings = replace(IKSettings.for_character(ch), w_com=1000.0, w_effector=10.0, w_effector_touch=1000.0)

    def errors(touching):
        kin = Kinematics(CollisionScene(ch.name, [MAT], None))
        q = ch.q_ref.copy()
        for _ in range(30):
            kin.compute(q)
            step = solve_step(
                kin, contacts=stance, com_target=com_goal, effector_targets=[(spec, goal)],
                settings=settings, touching=touching, lb=-0.05 * np.ones(kin.n), ub=0.05 * np.ones(kin.n),
            )
            q = pin.integrate(ch.model, q, step.dq)
        foot = np.linalg.norm(fk(ch, q).oMf[spec.frame_id].translation - goal.translation)
        return foot, np.linalg.norm(com_of(ch, q) - com_goal)

    (foot_free, com_free), (foot_touch, com_touch) = errors(frozenset()), errors(frozenset({swing}))
    assert foot_touch < 0.5 * foot_free, (foot_touch, foot_free)
    assert com_free < 0.5 * com_touch, (com_free, com_touch)
