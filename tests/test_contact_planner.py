"""Candidate-dot ranking and target COMs, checked with independent LPs (scipy HiGHS, newtons).

The independent static check: contact forces f_i = sum_k lambda_ik * ray_ik with the
friction pyramid written out here from the contact points and normals, total force and
moment balancing gravity at the COM.  A point is "reachable" when a COM exists that is
both held that way and inside the kinematic polytope.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import linprog

from planner.centroidal.kinematics import phase_polytope
from planner.centroidal.polytopes import Polytope
from planner.characters import load_character
from planner.game import contact_planner as cp, mat as matlib
from planner.game.settings import LATE_TOUCHDOWN

G = 9.81


def pyramid(normal, mu):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(n, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    return [n + mu * (math.cos(t) * a + math.sin(t) * b) for t in np.arange(4) * math.pi / 2]


def static_com_lp(phase, mass, polytope=None, com=None):
    """Feasibility (and a COM) of static equilibrium by forces, in newtons.

    Variables: lambda >= 0 per ray, plus the COM (free, or fixed to `com`).
    Returns the COM found or None.
    """
    cols, pts = [], []
    for c in phase.contacts:
        for p in c.points:
            for r in pyramid(c.rotation[:, 2], c.friction):
                cols.append(r)
                pts.append(p)
    cols, pts = np.array(cols), np.array(pts)
    n = len(cols)
    W = np.array([0.0, 0.0, -mass * G])
    # sum f = -W ; sum p x f + c x W = 0  ->  sum p x f - W x c = 0
    Aeq = np.zeros((6, n + 3))
    Aeq[:3, :n] = cols.T
    Aeq[3:, :n] = np.cross(pts, cols).T
    Aeq[3:, n:] = -np.array([[0, -W[2], W[1]], [W[2], 0, -W[0]], [-W[1], W[0], 0]])
    beq = np.concatenate([-W, np.zeros(3)])
    bounds = [(0, None)] * n + [(None, None)] * 3
    if com is not None:
        bounds[n:] = [(float(v), float(v)) for v in com]
    Aub = bub = None
    if polytope is not None:
        Aub = np.hstack([np.zeros((polytope.A.shape[0], n)), polytope.A])
        bub = polytope.b
    r = linprog(np.zeros(n + 3), A_ub=Aub, b_ub=bub, A_eq=Aeq, b_eq=beq, bounds=bounds, method="highs")
    return r.x[n:] if r.status == 0 else None


def test_intersection_depth_agrees_with_an_independent_chebyshev_lp():
    rng = np.random.default_rng(3)
    for _ in range(30):
        def box(centre, half):
            A = np.vstack([np.eye(3), -np.eye(3)])
            return Polytope(A, np.concatenate([centre + half, -(centre - half)]))
        p1 = box(rng.uniform(-1, 1, 3), rng.uniform(0.1, 0.6, 3))
        p2 = box(rng.uniform(-1, 1, 3), rng.uniform(0.1, 0.6, 3))
        t, x = cp.intersection_depth(p1, p2, cap=5.0)
        A = np.vstack([p1.A, p2.A])
        b = np.concatenate([p1.b, p2.b])
        norms = np.linalg.norm(A, axis=1)
        r = linprog([0, 0, 0, -1], A_ub=np.hstack([A, norms[:, None]]), b_ub=b,
                    bounds=[(None, None)] * 3 + [(-5, 5)], method="highs")
        assert r.status == 0
        assert t == pytest.approx(r.x[3], abs=1e-5)
        assert np.all(A @ x + t * norms <= b + 1e-5)


@pytest.fixture(scope="module")
def hyq_standing():
    ch = load_character("hyq")
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    placements = {e: {"position": data.oMf[ch.effector(e).frame_id].translation.tolist(), "yaw": 0.0}
                  for e in ch.reference_contacts}
    return ch, placements


def test_ranking_puts_reachable_dots_first_nearest_first_and_agrees_with_a_force_lp(hyq_standing):
    ch, placements = hyq_standing
    mat = matlib.layout(0.36, 0.13)
    eff = "lf_foot"
    start = placements[eff]["position"]
    excluded = {"blue-4": "occupied"}
    for colour in matlib.COLOURS:
        dots = matlib.dots_of_colour(mat, colour)
        ranked = cp.rank_candidates(ch, placements, 0.0, ch.q_ref[:2], eff, dots, dict(excluded), start)
        assert sorted(c.dot for c in ranked) == sorted(d["id"] for d in dots)
        tryable = [c for c in ranked if c.reason is None and not c.beyond]
        beyond = [c for c in ranked if c.beyond]
        assert ranked[:len(tryable) + len(beyond)] == tryable + beyond
        assert [c.distance for c in tryable] == sorted(c.distance for c in tryable)
        assert [c.depth for c in beyond] == sorted((c.depth for c in beyond), reverse=True)
        current = cp.phase_of(ch, placements, 0.0)
        swing = current.without(eff)
        for c in ranked:
            if c.dot in excluded:
                assert c.reason == "occupied"
                continue
            nxt = swing.with_contact(cp.contact_at(ch, eff, c.position, c.yaw, 0.0))
            K = phase_polytope("hyq", nxt)
            held_next = static_com_lp(nxt, ch.mass, K) is not None
            held_swing = static_com_lp(swing, ch.mass, K) is not None
            # the LPs accept a dot iff both quasi-static transitions exist (away from ties)
            if abs(c.depth) > 1e-4 or c.reason is not None:
                accepted = c.reason is None and not c.beyond
                assert accepted == (held_next and held_swing), (c, held_next, held_swing)
            # HyQ's TOML tries the others when forces alone hold a COM with and without the foot
            if c.beyond:
                assert c.reason is None and not (held_next and held_swing)
                assert static_com_lp(nxt, ch.mass) is not None and static_com_lp(swing, ch.mass) is not None


def test_static_com_target_is_held_by_forces_and_inside_the_kinematic_polytope(hyq_standing):
    ch, placements = hyq_standing
    current = cp.phase_of(ch, placements, 0.0)
    K = phase_polytope("hyq", current)
    far = np.array([2.0, -1.0, 3.0])
    com = cp.static_com_target(current, K, ch.mass, far)
    assert com is not None
    assert np.all(K.A @ com <= K.b + 1e-7)
    assert static_com_lp(current, ch.mass, com=com) is not None
    from planner.centroidal.equilibrium import static_margin
    assert static_margin(current, com, ch.mass) > 0.0


def test_static_com_target_is_none_when_no_com_can_be_held():
    ch = load_character("hyq")
    # two point feet: the support region is a segment, shrunk away by the margins and of
    # zero width anyway -- except exactly on it; put the kinematic polytope elsewhere
    from planner.centroidal.contacts import Phase
    ph = Phase((cp.contact_at(ch, "lf_foot", [0.3, 0.3, 0.0], 0.0, 0.0),
                cp.contact_at(ch, "rh_foot", [-0.3, -0.3, 0.0], 0.0, 0.0)))
    A = np.vstack([np.eye(3), -np.eye(3)])
    K = Polytope(A, np.array([2.0, 2.0, 1.0, -1.0, 1.0, 0.0]))   # x in [1, 2]: off the segment
    assert cp.static_com_target(ph, K, ch.mass, [1.5, 0.0, 0.5]) is None
    assert static_com_lp(ph, ch.mass, K) is None


# ---------------------------------------------------------------------------
# whole-body target postures, checked independently


def independent_collisions(ch, q, contact_effectors, mat, other_name, other_q):
    """Signed distances by pinocchio's own computeDistances / computeCollisions on freshly
    built geometry: the character's self pairs, its bodies vs the mat (except the bodies of
    effectors in contact) and vs every body of the other character (placed as fixed)."""
    import coal

    from planner.game.mat import collision_extents

    gm = pin.GeometryModel()
    for go in ch.collision_model.geometryObjects:
        gm.addGeometryObject(go)
    n_own = len(ch.collision_model.geometryObjects)
    hx, hy, th = collision_extents(mat)
    mat_id = gm.addGeometryObject(pin.GeometryObject("mat", 0, 0,
                                                     pin.SE3(np.eye(3), np.array([0, 0, -th / 2])),
                                                     coal.Box(2 * hx, 2 * hy, th)))
    och = load_character(other_name)
    od = och.model.createData()
    ogd = pin.GeometryData(och.collision_model)
    pin.updateGeometryPlacements(och.model, od, och.collision_model, ogd, np.asarray(other_q, float))
    other_ids = []
    for k, go in enumerate(och.collision_model.geometryObjects):
        other_ids.append(gm.addGeometryObject(pin.GeometryObject(
            f"other/{go.name}", 0, 0, pin.SE3(ogd.oMg[k]), go.geometry)))
    allowed = {n for e in contact_effectors for n in ch.effector(e).bodies}
    names = [go.name for go in ch.collision_model.geometryObjects]
    mat_pairs, other_pairs = [], []
    for i in range(n_own):
        if names[i] not in allowed:
            gm.addCollisionPair(pin.CollisionPair(i, mat_id))
            mat_pairs.append(len(gm.collisionPairs) - 1)
        for j in other_ids:
            gm.addCollisionPair(pin.CollisionPair(i, j))
            other_pairs.append(len(gm.collisionPairs) - 1)
    data = ch.model.createData()
    gd = pin.GeometryData(gm)
    pin.computeDistances(ch.model, data, gm, gd, np.asarray(q, float))
    d = np.array([r.min_distance for r in gd.distanceResults])
    self_gd = pin.GeometryData(ch.collision_model)
    self_hit = pin.computeCollisions(ch.model, ch.model.createData(), ch.collision_model, self_gd,
                                     np.asarray(q, float), False)
    pin.computeDistances(ch.model, ch.model.createData(), ch.collision_model, self_gd, np.asarray(q, float))
    return {"mat": float(d[mat_pairs].min()) if mat_pairs else math.inf,
            "other": float(d[other_pairs].min()), "self_collision": bool(self_hit),
            "self": float(min((r.min_distance for r in self_gd.distanceResults), default=math.inf))}


def check_target(ch, target, mat, other_name, other_q):
    from planner.centroidal.equilibrium import static_margin

    phase = target.phases[-1]
    data = ch.model.createData()
    com = pin.centerOfMass(ch.model, data, target.q)
    pin.framesForwardKinematics(ch.model, data, target.q)
    for c in phase.contacts:
        spec = ch.effector(c.effector)
        M = data.oMf[spec.frame_id]
        # the contact frame's origin; for a foot sphere its lowest point
        placed = spec.contact_points(M)[0] if spec.is_sphere else M.translation
        assert np.linalg.norm(placed - c.translation) < 1e-3, c.effector
        if ch.effector(c.effector).is_surface:
            assert M.rotation[2, 2] > 0.9999, f"{c.effector} not flat"
    assert static_margin(phase, com, ch.mass) >= 0.0
    assert static_com_lp(phase, ch.mass, com=com) is not None, "no contact forces hold this COM"
    lo, hi = ch.model.lowerPositionLimit[7:], ch.model.upperPositionLimit[7:]
    assert np.all(target.q[7:] >= lo - 1e-6) and np.all(target.q[7:] <= hi + 1e-6)
    d = independent_collisions(ch, target.q, phase.effectors, mat, other_name, other_q)
    assert not d["self_collision"]
    assert d["mat"] > -1e-4, d
    assert d["other"] > 0.0, d


@pytest.fixture(scope="module")
def opening():
    from planner.game import engine as game

    return game.new_game(("talos", "hyq"), 0)


@pytest.mark.parametrize("me, effector, colour", [
    (0, "left_foot", "blue"), (0, "right_foot", "red"), (0, "right_hand", "green"),
    (0, "left_hand", "red"), (1, "lf_foot", "blue"), (1, "rh_foot", "green"), (1, "lh_foot", "red")])
def test_every_accepted_target_posture_is_static_within_limits_and_collision_free(opening, me, effector,
                                                                                  colour):
    from planner.game import turn

    ctx = turn.TurnContext.build(opening, me)
    gen = turn.plan_targets(ctx, effector, colour)
    cands = next(gen)
    targets = list(gen)
    assert targets, cands
    other = opening["players"][1 - me]
    for t in targets:
        check_target(ctx.character, t, opening["mat"], other["character"], other["q"])
        assert t.dot.startswith(colour)


def test_a_dot_the_other_player_stands_over_is_never_chosen(opening):
    import copy

    import coal

    from planner.game import engine as game, turn

    st = copy.deepcopy(opening)
    st["options"]["block_height"] = 2.0   # the rule's column reaching HyQ's head
    hyq = st["players"][1]
    q = np.array(hyq["q"])
    q[0] -= 0.66                     # HyQ walks up to Talos: its head over row 1
    hyq["q"] = q.tolist()
    och = load_character("hyq")
    # independent: which blue dots does HyQ's body reach above? (pinocchio vs a column)
    blocked = set()
    for d in matlib.dots_of_colour(st["mat"], "blue"):
        gm = pin.GeometryModel()
        for go in och.collision_model.geometryObjects:
            gm.addGeometryObject(go)
        k = gm.addGeometryObject(pin.GeometryObject(
            "column", 0, 0, pin.SE3(np.eye(3), np.array(d["position"]) + [0, 0, 1.0]),
            coal.Cylinder(0.13, 2.0)))
        for i in range(k):
            gm.addCollisionPair(pin.CollisionPair(i, k))
        if pin.computeCollisions(och.model, och.model.createData(), gm, pin.GeometryData(gm), q, False):
            blocked.add(d["id"])
    assert "blue-1" in blocked       # the nearest blue dot to Talos's left foot
    ctx = turn.TurnContext.build(st, 0)
    gen = turn.plan_targets(ctx, "left_foot", "blue")
    cands = next(gen)
    for t in gen:
        assert t.dot not in blocked
    assert {c["dot"] for c in cands if c["result"] == "blocked by the other player"} == blocked
    with pytest.raises(game.GameInputError) as exc:
        game.play_turn(st, "left_foot", "blue-1")
    assert exc.value.field == "dot"


@pytest.mark.parametrize("effector, colour", [("left_hand", "green"), ("right_hand", "red")])
def test_a_free_hand_target_is_held_by_the_feet_alone(opening, effector, colour):
    """A hand in the air lands at the end of its move: the target's COM must be one the
    feet hold without it (force LP on the stance only), so the swing needs no hand."""
    from planner.game import turn

    ctx = turn.TurnContext.build(opening, 0)
    stance = ctx.phase()
    gen = turn.plan_targets(ctx, effector, colour)
    next(gen)
    target = next(gen)
    ch = ctx.character
    com = pin.centerOfMass(ch.model, ch.model.createData(), target.q)
    assert static_com_lp(stance, ch.mass, com=com) is not None
    check_target(ch, target, opening["mat"], "hyq", opening["players"][1]["q"])
    # and the move to it lands the hand late, once the COM has nearly reached the target
    rec = turn._move(ctx, target.phases, np.asarray(ctx.player["q"]), target.q, effector,
                     dict.fromkeys(turn.TIMING_KEYS, 0.0))
    assert rec.ok, rec.reason
    t_touch = rec.record["com_curve"]["switch_times"][0]
    duration = sum(p["duration"] for p in rec.record["com_curve"]["pieces"])
    assert t_touch >= LATE_TOUCHDOWN * duration - 1e-9
