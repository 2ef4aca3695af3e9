"""Whole-body motions checked frame by frame with forward kinematics and coal in the test,
independently of the generator's own quality figures."""
from dataclasses import replace

import coal
import numpy as np
import pinocchio as pin
import pytest

from planner.centroidal import trajectory
from planner.centroidal.contacts import Contact, Phase, surface_contact
from planner.centroidal.kinematics import effector_contact, phase_polytope
from planner.characters import load_character
from planner.game.contact_planner import static_com_target
from planner.wholebody.ik import solve_posture
from planner.wholebody.motion import MotionRequest, StancePhase, Swing, generate_motion
from tests.helpers import MAT, brute_self, com_of, dist, world_bodies

TOUCH_ZONE = 0.03   # an effector this close to the mat is at its contact (lifting or landing)


def reference_phase(ch):
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    return Phase(tuple(effector_contact(ch, e, data) for e in ch.reference_contacts))


def step_move(name, effector, offset, other=None, height=None, speed=1.0):
    """Phases P1 (all) -> P2 (lifted) -> P3 (placed), the 2PAC curve, the goal posture."""
    ch = load_character(name)
    p1 = reference_phase(ch)
    c = p1.contact(effector)
    moved = Contact(effector, c.rotation, c.translation + np.asarray(offset, float), c.local_points,
                    c.friction)
    phases = [p1, p1.without(effector), p1.with_contact(moved)]
    K = [phase_polytope(name, p) for p in phases]
    c0 = com_of(ch, ch.q_ref)
    goal_com = static_com_target(phases[-1], K[-1], ch.mass, c0)
    goal = solve_posture(name, ch.q_ref, phases[-1], com_target=goal_com, obstacles=[MAT], other=other)
    assert goal.ok, goal.reason
    curve = trajectory.plan(phases, c0, K, ch.mass, mode="2pac", goals=[None, None, goal_com],
                            timing=trajectory.Timing(speed=speed))
    request = MotionRequest(name, ch.q_ref, curve=curve, q_goal=goal.q, obstacles=[MAT], other=other,
                            swing_height=height)
    return ch, curve, request


def check_motion(ch, motion, curve, other=None):
    """The issue's checks, recomputed from the frames."""
    model = ch.model
    data = model.createData()
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    phase_idx = curve.phase_index(motion.curve_times)
    other_bodies = None
    if other is not None:
        och = load_character(other[0])
        other_bodies = world_bodies(och, np.asarray(other[1], float))
    gdata = pin.GeometryData(ch.collision_model)
    worst = {"drift": 0.0, "com": 0.0, "mat": np.inf, "other": np.inf, "self": np.inf}
    for k, (t, q) in enumerate(zip(motion.curve_times, motion.q)):
        pin.framesForwardKinematics(model, data, q)
        phase = curve.phases[phase_idx[k]]
        # the motion holds the phase's contacts, but for a frame between two tracked ones
        # across a switch (the IK may run at a fraction of the frame rate)
        if set(motion.contacts[k]) != set(phase.effectors):
            assert np.min(np.abs(curve.switch_times - t)) <= 2.0 / 50 + 1e-9, f"contacts at frame {k}"
        # stance contacts: every contact point where the phase puts it
        for c in phase.contacts:
            if c.effector not in motion.contacts[k]:
                continue
            spec = ch.effector(c.effector)
            M = data.oMf[spec.frame_id]
            pts = spec.contact_points(M)
            worst["drift"] = max(worst["drift"], np.max(np.linalg.norm(pts - c.points, axis=1)))
        gap = pin.centerOfMass(model, data, q) - curve.position(t)
        worst["com"] = max(worst["com"], np.linalg.norm(gap[:2]))
        worst["com_height"] = max(worst.get("com_height", 0.0), abs(gap[2]))
        assert np.all(q[7:] >= lo - 1e-9) and np.all(q[7:] <= hi + 1e-9), f"joint limits at frame {k}"
        # the mat: only effectors at (or within a few cm of) the mat may touch it
        touching = set(phase.effectors) | {e for e, s in ch.effectors.items()
                                           if data.oMf[s.frame_id].translation[2] < TOUCH_ZONE}
        allowed = {b for e in touching for b in ch.effector(e).bodies}
        bodies = world_bodies(ch, q)
        for n, g, M in bodies:
            if n not in allowed:
                worst["mat"] = min(worst["mat"], dist(g, M, MAT.geometry, MAT.placement))
            if other_bodies is not None:
                for _, g2, M2 in other_bodies:
                    worst["other"] = min(worst["other"], dist(g, M, g2, M2))
        pin.computeDistances(model, data, ch.collision_model, gdata, q)
        worst["self"] = min(worst["self"], min(r.min_distance for r in gdata.distanceResults))
    assert worst["drift"] < 1e-3, worst
    assert worst["com"] < 1e-2 and worst.get("com_height", 0.0) < 3e-2, worst
    assert worst["mat"] >= 0.0, worst
    assert worst["other"] >= 0.0, worst
    assert worst["self"] >= 0.0, worst
    # touch-down: the first frame in the landing phase has the effector flat on its target
    last = curve.phases[-1]
    k = int(np.argmax(phase_idx == len(curve.phases) - 1))
    pin.framesForwardKinematics(model, data, motion.q[k])
    for c in last.contacts:
        spec = ch.effector(c.effector)
        M = data.oMf[spec.frame_id]
        pts = spec.contact_points(M)
        assert np.max(np.linalg.norm(pts - c.points, axis=1)) < 5e-3
        if spec.is_surface:
            assert M.rotation[:, 2] @ c.rotation[:, 2] > np.cos(np.radians(1.0))
    return worst


def swing_apex(ch, motion, effector):
    model = ch.model
    data = model.createData()
    z = []
    for q in motion.q:
        pin.framesForwardKinematics(model, data, q)
        z.append(data.oMf[ch.effector(effector).frame_id].translation[2])
    return max(z)


@pytest.mark.parametrize("name,effector,offset", [
    ("hyq", "lf_foot", [0.12, 0.02, 0.0]),
    ("talos", "right_foot", [0.2, -0.03, 0.0]),
])
def test_step_along_a_2pac_curve_passes_the_checks(name, effector, offset):
    ch, curve, request = step_move(name, effector, offset)
    motion = generate_motion(request)
    assert motion.ok, motion.reason
    check_motion(ch, motion, curve)
    # the record itself
    assert motion.q.shape == (len(motion.times), ch.model.nq)
    # on the curve's clock (the motion may be slowed down around a jolt, planner.wholebody.retiming)
    assert motion.curve_times[-1] == pytest.approx(curve.duration)
    assert motion.times[-1] >= motion.curve_times[-1] - 1e-12
    assert np.all(np.diff(motion.times) <= 1.0 / 50 + 1e-12)
    assert [s.kind for s in motion.switches] == ["lift", "touch"]
    # (to within the interpolation between frames of the clocks' piecewise-linear map)
    at = np.interp(motion.switch_times, motion.times, motion.curve_times)
    assert at == pytest.approx(curve.switch_times, abs=1e-3)
    k = np.searchsorted(motion.times, motion.switch_times[0] + 1e-9)
    assert effector not in motion.contacts[k] and effector in motion.contacts[-1]
    # the effector was lifted clear of the mat
    assert swing_apex(ch, motion, effector) > 0.04
    # quality figures agree with an independent recomputation
    # (horizontal: the height is checked on its own, with its own tolerance)
    gaps = np.array([com_of(ch, q) - curve.position(t) for t, q in zip(motion.curve_times, motion.q)])
    horizontal = np.linalg.norm(gaps[:, :2], axis=1).max()
    assert motion.quality["max_com_error"] == pytest.approx(horizontal, abs=1e-9)
    assert motion.quality["max_com_height_error"] == pytest.approx(np.abs(gaps[:, 2]).max(), abs=1e-9)
    # the least self distance over the played frames, exact although most frames only hold
    # a bound (those that reused a nearby frame's distances); to within 1e-5 m, a few times
    # coal's GJK tolerance (the frames' own queries and this check take different paths to
    # the distance)
    least = min(min(brute_self(ch, q).values()) for q in motion.q)
    assert motion.quality["min_distance_self"] == pytest.approx(least, abs=1e-5)


def test_the_exact_least_self_distance_searches_each_frame_from_its_own_bounds(monkeypatch):
    """A motion's least self distance is made exact over the frames that only hold a bound,
    each searched from the collision bounds its figures came with: a couple of distance
    calls per frame searched, where the last frame's bounds (the frames go in order of their
    bounds, not of time) left some twenty pairs in doubt. The value is the brute-force one."""
    from planner.wholebody import collision, motion as motion_module

    ch, _, request = step_move("talos", "right_foot", [0.2, -0.03, 0.0])
    calls = {"distance": 0, "queries": 0, "searching": False}
    witness, exact_self, query = collision._witness, motion_module._exact_self, collision.CollisionScene.query

    def counted_witness(*a, **k):
        calls["distance"] += calls["searching"]
        return witness(*a, **k)

    def counted_query(self, *a, **k):
        calls["queries"] += calls["searching"]
        return query(self, *a, **k)

    def searching(*a, **k):
        calls["searching"] = True
        try:
            return exact_self(*a, **k)
        finally:
            calls["searching"] = False

    monkeypatch.setattr(collision, "_witness", counted_witness)
    monkeypatch.setattr(collision.CollisionScene, "query", counted_query)
    monkeypatch.setattr(motion_module, "_exact_self", searching)
    motion = generate_motion(request)
    assert motion.ok, motion.reason
    assert calls["queries"] > 0
    assert calls["distance"] <= 4 * calls["queries"], calls
    least = min(min(brute_self(ch, q).values()) for q in motion.q)
    assert motion.quality["min_distance_self"] == pytest.approx(least, abs=1e-5)


def hyq_doing_the_splits(front_left_foot_xy):
    """HyQ, legs splayed sideways, its front-left foot on the mat at the given point."""
    hyq = load_character("hyq")
    q = hyq.q_ref.copy()
    for joint, spread in (("lf_haa_joint", -0.7), ("lh_haa_joint", -0.7), ("rf_haa_joint", 0.7),
                          ("rh_haa_joint", 0.7)):
        q[hyq.model.joints[hyq.model.getJointId(joint)].idx_q] += spread
    # front-left shin upright in the sagittal plane (knee bent as much as the hip)
    q[hyq.model.joints[hyq.model.getJointId("lf_kfe_joint")].idx_q] = -0.75
    data = hyq.model.createData()
    pin.framesForwardKinematics(hyq.model, data, q)
    foot = data.oMf[hyq.effector("lf_foot").frame_id].translation
    q[:3] += np.array([front_left_foot_xy[0] - foot[0], front_left_foot_xy[1] - foot[1], -foot[2]])
    return q


def test_swing_goes_over_the_other_character_in_its_way():
    """HyQ's front-left foot and shin lie across the path of Talos's right foot."""
    q_hyq = hyq_doing_the_splits((0.16, -0.085))
    other = ("hyq", q_hyq)
    # a slower move: going over the shin takes a higher swing, which at the default speed
    # would ask more than Talos's knee velocity limit allows
    talos, curve, request = step_move("talos", "right_foot", [0.33, 0.0, 0.0], other=other, speed=0.6,
                                      height=0.05)
    # a 5 cm swing would hit HyQ's shin half way: check the premise
    hyq = load_character("hyq")
    shin = [(g, M) for n, g, M in world_bodies(hyq, q_hyq) if n in ("lf_lowerleg_0", "lf_foot_0")]
    cm = talos.collision_model
    sole = cm.geometryObjects[cm.getGeometryId("leg_right_6_link_0")].geometry
    data = talos.model.createData()
    pin.framesForwardKinematics(talos.model, data, talos.q_ref)
    gdata = pin.GeometryData(talos.collision_model)
    pin.updateGeometryPlacements(talos.model, data, talos.collision_model, gdata, talos.q_ref)
    M = pin.SE3(gdata.oMg[talos.collision_model.getGeometryId("leg_right_6_link_0")])
    M.translation = M.translation + [0.165, 0.0, 0.05]     # half way, 5 cm up
    assert min(dist(sole, M, g, Mg) for g, Mg in shin) < 0.0
    motion = generate_motion(request)
    assert motion.ok, motion.reason
    worst = check_motion(talos, motion, curve, other)
    assert worst["other"] >= 0.0
    # the swing was raised above the requested 5 cm to get over HyQ's foot and shin
    assert swing_apex(talos, motion, "right_foot") > 0.07
    assert motion.quality["min_distance_other"] == pytest.approx(worst["other"], abs=1e-6)


def test_lifted_foot_ends_at_the_goal_posture_in_the_air():
    ch = load_character("hyq")
    p1 = reference_phase(ch)
    rest = p1.without("rf_foot")
    phases = [p1, rest]
    K = [phase_polytope("hyq", p) for p in phases]
    c0 = com_of(ch, ch.q_ref)
    goal_com = static_com_target(rest, K[-1], ch.mass, c0)
    goal = solve_posture("hyq", ch.q_ref, rest, com_target=goal_com, obstacles=[MAT], lift="rf_foot")
    assert goal.ok, goal.reason
    curve = trajectory.plan(phases, c0, K, ch.mass, mode="2pac", goals=[None, goal_com])
    motion = generate_motion(MotionRequest("hyq", ch.q_ref, curve=curve, q_goal=goal.q, obstacles=[MAT]))
    assert motion.ok, motion.reason
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, motion.q[-1])
    pin.framesForwardKinematics(ch.model, data2 := ch.model.createData(), goal.q)
    fid = ch.effector("rf_foot").frame_id
    assert np.linalg.norm(data.oMf[fid].translation - data2.oMf[fid].translation) < 5e-3
    assert data.oMf[fid].translation[2] > 0.04
    assert [s.kind for s in motion.switches] == ["lift"]


def test_explicit_schedule_with_a_straight_com_line():
    """Without a ComCurve: sampled COM, stance phases and a swing given by hand."""
    ch = load_character("hyq")
    p1 = reference_phase(ch)
    c = p1.contact("lh_foot")
    moved = Contact("lh_foot", c.rotation, c.translation + [0.1, 0.0, 0.0], c.local_points, c.friction)
    p2, p3 = p1.without("lh_foot"), p1.with_contact(moved)
    c0 = com_of(ch, ch.q_ref)
    c1 = c0 + [0.05, -0.05, 0.0]
    times = np.linspace(0.0, 1.5, 16)
    com = c0 + np.outer(np.clip(times / 0.5, 0, 1), c1 - c0)
    from planner.wholebody.motion import ComSamples
    request = MotionRequest("hyq", ch.q_ref, com=ComSamples(times, com), obstacles=[MAT],
                            phases=[StancePhase(0.0, 0.6, p1), StancePhase(0.6, 1.2, p2),
                                    StancePhase(1.2, 1.5, p3)],
                            swings=[Swing("lh_foot", 0.6, 1.2, c, moved)])
    motion = generate_motion(request)
    assert motion.ok, motion.reason
    model, data = ch.model, ch.model.createData()
    for t, q in zip(motion.curve_times, motion.q):
        expected = np.array([np.interp(t, times, com[:, i]) for i in range(3)])
        assert np.linalg.norm(com_of(ch, q) - expected) < 1e-2
    pin.framesForwardKinematics(model, data, motion.q[-1])
    M = data.oMf[ch.effector("lh_foot").frame_id]
    assert np.linalg.norm(ch.effector("lh_foot").contact_points(M)[0] - moved.translation) < 5e-3


def test_bad_requests_are_clear_errors():
    ch = load_character("hyq")
    _, curve, _ = step_move("hyq", "lf_foot", [0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match="q_start"):
        generate_motion(MotionRequest("hyq", np.zeros(4), curve=curve))
    with pytest.raises(ValueError, match="rate"):
        generate_motion(MotionRequest("hyq", ch.q_ref, curve=curve, rate=0.0))
    with pytest.raises(ValueError, match="curve"):
        generate_motion(MotionRequest("hyq", ch.q_ref))
    with pytest.raises(ValueError, match="duration"):
        generate_motion(MotionRequest("hyq", ch.q_ref, com=lambda t: np.zeros(3),
                                      phases=[StancePhase(0, 1, reference_phase(ch))]))


def hyq_under_a_bar(clearance):
    """HyQ standing on the mat with a bar `clearance` above its trunk, and a COM reference
    that rises 10 cm through a transition point half way and comes back."""
    from planner.wholebody.collision import Obstacle
    from planner.wholebody.motion import ComSamples

    ch = load_character("hyq")
    phase = reference_phase(ch)
    top = -np.inf
    for name, g, M in world_bodies(ch, ch.q_ref):
        if name == "trunk_0":
            top = max(top, (np.array(g.points()) @ M.rotation.T + M.translation)[:, 2].max())
    bar = Obstacle("bar", coal.Box(0.2, 1.0, 0.05),
                   pin.SE3(np.eye(3), np.array([0.0, 0.0, top + clearance + 0.025])), support=False)
    c0 = com_of(ch, ch.q_ref)

    def through(mid):
        ts = np.linspace(0.0, 2.0, 41)
        s = np.sin(np.pi * ts / 2.0) ** 2
        return ComSamples(ts, c0 + np.outer(s, np.asarray(mid, float) - c0))

    mid = c0 + [0.0, 0.0, 0.1]
    request = MotionRequest("hyq", ch.q_ref, com=through(mid), phases=[StancePhase(0.0, 2.0, phase)],
                            obstacles=[MAT, bar])
    return ch, bar, c0, mid, through, request


def test_root_collision_moves_the_transition_point_away_from_the_obstacle():
    from planner.wholebody.motion import generate_with_root_adaptation

    ch, bar, c0, mid, through, request = hyq_under_a_bar(0.04)
    # the reference would push the trunk 6 cm into the bar: the IK alone cannot track it
    plain = generate_motion(replace(request, stop_early=False))
    assert not plain.ok
    assert max(plain.quality["max_com_error"], plain.quality["max_com_height_error"]) > 0.03
    motion = generate_with_root_adaptation(request, [mid], lambda pts: through(pts[0]))
    assert motion.ok, motion.reason
    rounds = motion.adaptation["rounds"]
    assert len(rounds) >= 2 and motion.adaptation["root_clear"]
    final = np.array(rounds[-1]["points"][0])
    # moved along the bar's normal (down), by about the 6 cm of penetration, no sideways
    assert final[2] < mid[2] - 0.04
    assert np.linalg.norm(final[:2] - mid[:2]) < 0.01
    # independent checks of the returned frames against the rebuilt reference
    ref = through(final)
    for t, q in zip(motion.curve_times, motion.q):
        want = np.array([np.interp(t, ref.times, ref.com[:, i]) for i in range(3)])
        assert np.linalg.norm(com_of(ch, q) - want) < 1e-2
        for name, g, M in world_bodies(ch, q):
            assert dist(g, M, bar.geometry, bar.placement) > -1e-4, name


def test_root_adaptation_stops_when_the_point_would_leave_its_phase():
    from planner.wholebody.motion import generate_with_root_adaptation

    ch, bar, c0, mid, through, request = hyq_under_a_bar(0.04)
    # the transition point may not go below 7 cm over the start COM: the 6 cm move is refused
    motion = generate_with_root_adaptation(
        request, [mid], lambda pts: through(pts[0]) if pts[0][2] > c0[2] + 0.07 else None)
    assert motion.status == "best_effort"
    assert "phase constraints" in motion.reason
    assert motion.adaptation["rounds"][0]["root_penetration"] > 0.05


def test_talos_hand_flies_to_the_mat_and_lands_flat():
    """A free hand (not in contact at the start) put palm down on the mat."""
    from planner.game.contact_planner import com_region
    from planner.wholebody.motion import ComSamples

    ch = load_character("talos")
    feet = reference_phase(ch)
    hand = surface_contact("left_hand", np.eye(3), [0.45, 0.25, 0.0], 0.035, 0.05, 0.6)
    target = feet.with_contact(hand)
    region = com_region(target, phase_polytope("talos", target), ch.mass)
    goal = solve_posture("talos", ch.q_ref, target, com_polytope=region, obstacles=[MAT])
    assert goal.ok, goal.reason
    c0 = com_of(ch, ch.q_ref)
    times = np.linspace(0.0, 2.5, 51)
    s = np.clip(times / 2.0, 0.0, 1.0)
    s = s * s * (3 - 2 * s)
    com = c0 + np.outer(s, goal.com - c0)
    request = MotionRequest("talos", ch.q_ref, com=ComSamples(times, com), q_goal=goal.q, obstacles=[MAT],
                            phases=[StancePhase(0.0, 1.6, feet), StancePhase(1.6, 2.5, target)],
                            swings=[Swing("left_hand", 0.0, 1.6, None, hand)])
    motion = generate_motion(request)
    assert motion.ok, motion.reason
    model, data = ch.model, ch.model.createData()
    spec = ch.effector("left_hand")
    k = int(np.searchsorted(motion.curve_times, 1.6 - 1e-9))
    for q in motion.q[k:]:
        pin.framesForwardKinematics(model, data, q)
        M = data.oMf[spec.frame_id]
        pts = spec.contact_points(M)
        assert np.max(np.linalg.norm(pts - hand.points, axis=1)) < 5e-3     # corners: placed and flat
    # the feet never moved, the COM followed, nothing went through the mat
    for t, q in zip(motion.curve_times, motion.q):
        pin.framesForwardKinematics(model, data, q)
        for c in feet.contacts:
            sp = ch.effector(c.effector)
            M = data.oMf[sp.frame_id]
            assert np.max(np.linalg.norm(sp.contact_points(M) - c.points, axis=1)) < 1e-3
        want = np.array([np.interp(t, times, com[:, i]) for i in range(3)])
        assert np.linalg.norm(com_of(ch, q) - want) < 1e-2


@pytest.mark.slow
def test_table5_protocol_full_run():
    """The paper's Table 5 protocol at full size (about 1000 transitions, ~20 min).

    Guards the measured level (bench: 97 / 100 / 80 % on 89 / 94 / 75 problems; the paper
    reports 97 / 88 / 73 % with the kinematic constraints): at least 95 % of 2- and
    3-contact transitions and the paper's 73 % of 4-contact ones tracked, and the
    kinematic constraints never making it worse."""
    from planner.bench.motion import table5

    counts = table5(budget=None, problems=334, seed=17)
    floor = {2: 95.0, 3: 95.0, 4: 73.0}
    for n in (2, 3, 4):
        c = counts[n]
        assert c["problems"] == 334
        assert 100.0 * c["with"] / c["problems"] >= floor[n], (n, c)
        assert c["with"] >= c["without"] - 0.02 * c["problems"], (n, c)


def test_tracking_stops_at_the_first_frame_that_fails_the_motion_with_the_same_frames():
    from planner.wholebody.settings import COM_HEIGHT_TOLERANCE, COM_TOLERANCE

    ch, bar, c0, mid, through, request = hyq_under_a_bar(0.04)
    full = generate_motion(replace(request, stop_early=False))
    early = generate_motion(request)
    assert not full.ok and not early.ok and "tracking stopped" in early.reason
    # recomputed from the full run's frames with pinocchio and coal: the first frame with
    # the COM beyond its tolerances (horizontal, vertical) or a body in the bar
    beyond = []
    for t, q in zip(full.times, full.q):
        ref = np.array([np.interp(t, request.com.times, request.com.com[:, i]) for i in range(3)])
        gap = com_of(ch, q) - ref
        hit = min(dist(g, M, bar.geometry, bar.placement) for _, g, M in world_bodies(ch, q)) < -1e-4
        beyond.append(np.linalg.norm(gap[:2]) > COM_TOLERANCE or abs(gap[2]) > COM_HEIGHT_TOLERANCE or hit)
    k = beyond.index(True)
    assert len(early.times) == k + 1 < len(full.times)
    assert early.quality["stopped_early"] and early.quality["planned_frames"] == len(full.times)
    # the frames it did track are those of the full run (counted in frames, not timed)
    assert np.array_equal(early.q, full.q[: k + 1])
    assert np.array_equal(early.times, full.times[: k + 1])
    # a motion that tracks is never stopped
    ok = generate_motion(replace(request, obstacles=[MAT]))
    assert ok.ok and not ok.quality["stopped_early"] and ok.times[-1] >= full.times[-1] - 1e-12


def test_sole_heights_are_the_lowest_vertex_of_each_effectors_bodies():
    """Per effector, the height above the mat of its lowest point: for Talos's soles and hands
    the lowest vertex of their collision bodies, placed by Pinocchio's geometry placements and
    coal's own vertex lists here; for HyQ's feet the sphere's bottom. Random configurations."""
    from planner.wholebody import motion as motion_module
    from planner.wholebody.collision import CollisionScene

    rng = np.random.default_rng(3)
    for name in ("talos", "hyq"):
        ch = load_character(name)
        scene = CollisionScene(name, [MAT], None)
        soles = motion_module._soles(scene)
        data = ch.model.createData()
        for _ in range(20):
            q = pin.randomConfiguration(ch.model)
            q[:3] = rng.normal(size=3)
            pin.framesForwardKinematics(ch.model, data, q)
            pin.computeJointJacobians(ch.model, data, q)
            heights = motion_module._sole_heights(data, scene.bodies.poses(data), soles)
            bodies = {n: (g, M) for n, g, M in world_bodies(ch, q)}
            for e, spec in ch.effectors.items():
                if spec.is_sphere:
                    lowest = data.oMf[spec.frame_id].translation[2] - spec.sphere_radius
                else:
                    placed = [bodies[b] for b in spec.bodies if hasattr(bodies[b][0], "points")]
                    lowest = min(float(np.min(np.asarray(g.points()) @ M.rotation[2])) + M.translation[2]
                                 for g, M in placed)
                assert heights[e] == pytest.approx(lowest, abs=1e-12), (name, e)
