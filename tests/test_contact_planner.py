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

from planner import contact_planner as cp
from planner import mat as matlib
from planner.characters import load_character
from planner.kinematics import phase_polytope
from planner.polytopes import Polytope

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
        tryable = [c for c in ranked if c.reason is None]
        assert ranked[:len(tryable)] == tryable
        assert [c.distance for c in tryable] == sorted(c.distance for c in tryable)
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
            # a dot is tryable iff both quasi-static transitions exist (away from ties)
            if abs(c.depth) > 1e-4 or c.reason is not None:
                assert (c.reason is None) == (held_next and held_swing), (c, held_next, held_swing)


def test_static_com_target_is_held_by_forces_and_inside_the_kinematic_polytope(hyq_standing):
    ch, placements = hyq_standing
    current = cp.phase_of(ch, placements, 0.0)
    K = phase_polytope("hyq", current)
    far = np.array([2.0, -1.0, 3.0])
    com = cp.static_com_target(current, K, ch.mass, far)
    assert com is not None
    assert np.all(K.A @ com <= K.b + 1e-7)
    assert static_com_lp(current, ch.mass, com=com) is not None
    from planner.equilibrium import static_margin
    assert static_margin(current, com, ch.mass) > 0.0


def test_static_com_target_is_none_when_no_com_can_be_held():
    ch = load_character("hyq")
    # two point feet: the support region is a segment, shrunk away by the margins and of
    # zero width anyway -- except exactly on it; put the kinematic polytope elsewhere
    from planner.contacts import Phase
    ph = Phase((cp.contact_at(ch, "lf_foot", [0.3, 0.3, 0.0], 0.0, 0.0),
                cp.contact_at(ch, "rh_foot", [-0.3, -0.3, 0.0], 0.0, 0.0)))
    A = np.vstack([np.eye(3), -np.eye(3)])
    K = Polytope(A, np.array([2.0, 2.0, 1.0, -1.0, 1.0, 0.0]))   # x in [1, 2]: off the segment
    assert cp.static_com_target(ph, K, ch.mass, [1.5, 0.0, 0.5]) is None
    assert static_com_lp(ph, ch.mass, K) is None
