import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from planner.centroidal.contacts import Phase, point_contact, surface_contact
from planner.centroidal.polytopes import Polytope
from planner.centroidal.transition import (
    Cost,
    TransitionInfeasible,
    chain_transitions,
    is_removal,
    lateral_axis,
    qp6,
    qp13,
    transition_point,
)


def box(lo, hi):
    return Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -np.asarray(lo)]))


def flat_feet(rng, k):
    """k feet on flat ground: the static region is the hull of the contact points."""
    ang = np.sort(rng.uniform(0, 2 * np.pi, k)) if k > 2 else np.array([0.3, 2.9])[:k]
    contacts = []
    for i, a in enumerate(ang):
        r = rng.uniform(0.2, 0.4)
        contacts.append(
            surface_contact(f"e{i}", np.eye(3), [r * np.cos(a), r * np.sin(a), 0.0], 0.05, 0.03, 0.7)
        )
    return Phase(tuple(contacts))


def hull_region(phase):
    """(A, a) of the convex hull of the contact points in xy, independent of planner code."""
    pts = phase.points()[:, :2]
    h = ConvexHull(pts)
    A2, a = h.equations[:, :2], -h.equations[:, 2]
    return np.hstack([A2, np.zeros((len(a), 1))]), a


def force_equality(phase):
    """G beta = D c + d of eq (12) in units of the weight, written out here."""
    V = phase.generators()
    P = np.repeat(phase.points(), 4, axis=0)
    G = np.vstack([V, np.cross(P, V.T).T])
    D = np.zeros((6, 3))
    D[3, 1], D[4, 0] = 1.0, -1.0  # e_z x c ... moment of the weight, (c_y, -c_x)
    d = np.array([0, 0, 1.0, 0, 0, 0])
    return G, D, d


def random_problem(rng):
    phase = flat_feet(rng, rng.integers(3, 5))
    centre = phase.points().mean(axis=0)
    lo = centre + np.r_[rng.uniform(-0.5, 0.1, 2), 0.3]
    hi = lo + np.r_[rng.uniform(0.2, 0.6, 2), 0.3]
    c_prev = centre + np.r_[rng.uniform(-0.6, 0.6, 2), rng.uniform(0.2, 0.8)]
    return phase, box(lo, hi), c_prev


def feasible_samples(A, a, kin, n=60):
    lo, hi = -kin.b[3:], kin.b[:3]
    g = np.stack(
        np.meshgrid(*[np.linspace(lo[i], hi[i], n if i < 2 else 12) for i in range(3)], indexing="ij"), -1
    ).reshape(-1, 3)
    return g[np.all(g @ A.T <= a, axis=1)]


def test_qp6_and_qp13_give_the_same_point_on_random_problems():
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(60):
        phase, kin, c_prev = random_problem(rng)
        A, a = hull_region(phase)
        t6 = qp6(A, a, kin, c_prev)
        t13 = qp13(*force_equality(phase), kin, c_prev)
        assert t6.quasi_static == t13.quasi_static
        if t6.quasi_static:
            assert np.allclose(t6.point, t13.point, atol=1e-6)
            compared += 1
    assert compared > 20


def test_a_static_point_has_exactly_zero_slack_and_lies_in_both_sets():
    rng = np.random.default_rng(1)
    for _ in range(30):
        phase, kin, c_prev = random_problem(rng)
        A, a = hull_region(phase)
        if len(feasible_samples(A, a, kin, 20)) == 0:
            continue
        t = qp6(A, a, kin, c_prev)
        assert t.slack == 0.0 or t.slack < 1e-9
        assert np.all(A @ t.point <= a + 1e-7) and kin.contains(t.point, 1e-7)


def test_without_a_static_solution_the_slack_is_positive_and_the_point_kinematic():
    # figure 5: kinematic box far beside the support polygon
    rng = np.random.default_rng(2)
    phase = flat_feet(rng, 3)
    A, a = hull_region(phase)
    kin = box([2.0, 2.0, 0.4], [2.5, 2.5, 0.8])
    for t in (qp6(A, a, kin, [0, 0, 0.5]), qp13(*force_equality(phase), kin, [0, 0, 0.5])):
        assert t.slack > 0.5 and not t.quasi_static
        assert kin.contains(t.point, 1e-7)
    # the least violating point is the corner of the box nearest the polygon
    assert np.allclose(qp6(A, a, kin, [0, 0, 0.5]).point[:2], [2.0, 2.0], atol=1e-6)


def test_empty_kinematic_polytope_is_reported_not_crashed():
    rng = np.random.default_rng(3)
    phase = flat_feet(rng, 3)
    A, a = hull_region(phase)
    empty = box([0, 0, 1.0], [0.1, 0.1, 0.5])  # z >= 1 and z <= 0.5
    with pytest.raises(TransitionInfeasible):
        qp6(A, a, empty, [0, 0, 0.7])
    with pytest.raises(TransitionInfeasible):
        qp13(*force_equality(phase), empty, [0, 0, 0.7])


@pytest.mark.parametrize("backend", ["daqp", "proxsuite"])
def test_backends_return_the_same_transition(backend):
    rng = np.random.default_rng(4)
    for _ in range(10):
        phase, kin, c_prev = random_problem(rng)
        A, a = hull_region(phase)
        ref = qp6(A, a, kin, c_prev, backend="daqp")
        got = qp6(A, a, kin, c_prev, backend=backend)
        assert got.backend == backend
        assert np.allclose(ref.point, got.point, atol=1e-5)


def test_nearest_point_is_optimal_against_dense_sampling():
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(20):
        phase, kin, c_prev = random_problem(rng)
        A, a = hull_region(phase)
        S = feasible_samples(A, a, kin)
        if len(S) == 0:
            continue
        t = qp6(A, a, kin, c_prev)
        best = np.min(np.linalg.norm(S - c_prev, axis=1))
        assert np.linalg.norm(t.point - c_prev) <= best + 1e-9
        # and sampling gets close to it: the QP is not merely feasible but near the true optimum
        assert best - np.linalg.norm(t.point - c_prev) < 0.03
        checked += 1
    assert checked > 5


def _lp_optimum(c, A, a, kin):
    res = linprog(
        c,
        A_ub=np.vstack([A, kin.A]),
        b_ub=np.concatenate([a, kin.b]),
        bounds=[(None, None)] * 3,
        method="highs",
    )
    assert res.status == 0
    return res.fun


def test_linear_cost_variants_reach_the_linear_programme_optimum():
    rng = np.random.default_rng(6)
    heading = np.array([np.cos(0.4), np.sin(0.4), 0.0])
    left = np.array([-np.sin(0.4), np.cos(0.4), 0.0])
    assert np.allclose(lateral_axis(heading), left)
    checked = 0
    for _ in range(20):
        phase, kin, c_prev = random_problem(rng)
        A, a = hull_region(phase)
        if len(feasible_samples(A, a, kin, 20)) == 0:
            continue
        low = qp6(A, a, kin, c_prev, Cost("lowest"))
        assert low.point[2] == pytest.approx(_lp_optimum([0, 0, 1], A, a, kin), abs=1e-4)
        right = qp6(A, a, kin, c_prev, Cost("right", heading=heading))
        assert left @ right.point == pytest.approx(_lp_optimum(left, A, a, kin), abs=1e-4)
        groovy = qp13(*force_equality(phase), kin, c_prev, Cost("groovy", heading=heading))
        lo, hi = _lp_optimum(left, A, a, kin), -_lp_optimum(-left, A, a, kin)
        widest = max(hi - left @ c_prev, left @ c_prev - lo)
        assert abs(left @ (groovy.point - c_prev)) == pytest.approx(widest, abs=1e-4)
        checked += 1
    assert checked > 5


def test_target_and_tired_costs_pick_the_nearest_feasible_point_to_their_aim():
    rng = np.random.default_rng(7)
    for _ in range(10):
        phase, kin, c_prev = random_problem(rng)
        A, a = hull_region(phase)
        S = feasible_samples(A, a, kin)
        if len(S) == 0:
            continue
        target = c_prev + rng.normal(size=3) * 0.3
        t = qp6(A, a, kin, c_prev, Cost("target", target=target))
        assert np.linalg.norm(t.point - target) <= np.min(np.linalg.norm(S - target, axis=1)) + 1e-9
        goal = c_prev + rng.normal(size=3) * 0.3
        tired = qp6(A, a, kin, c_prev, Cost("tired", goal=goal))
        travel = lambda c: np.sum((c - c_prev) ** 2, axis=-1) + np.sum((c - goal) ** 2, axis=-1)  # noqa: B023 - used in this iteration only
        assert travel(tired.point) <= travel(S).min() + 1e-9


def test_cost_variants_need_their_data():
    with pytest.raises(ValueError):
        Cost("target")
    with pytest.raises(ValueError):
        Cost("right")
    with pytest.raises(ValueError):
        Cost("silly")


def test_force_margin_keeps_the_point_strictly_static():
    equilibrium = pytest.importorskip("planner.centroidal.equilibrium")
    rng = np.random.default_rng(8)
    for _ in range(10):
        phase, kin, c_prev = random_problem(rng)
        t = qp13(*equilibrium.wrench_equality(phase, 50.0), kin, c_prev, margin=1e-3)
        if t.quasi_static:
            assert equilibrium.static_margin(phase, t.point, 50.0) >= 1e-3 - 1e-7


def test_transition_point_uses_fewer_contacts_for_equilibrium_in_both_formulations():
    pytest.importorskip("planner.centroidal.equilibrium")
    rng = np.random.default_rng(9)
    four = flat_feet(rng, 4)
    three = four.without("e0")
    kin = box([-0.5, -0.5, 0.4], [0.5, 0.5, 0.9])
    A, a = hull_region(three)
    for before, after in ((four, three), (three, four)):
        assert is_removal(before, after) == (len(after) < len(before))
        t13 = transition_point(before, after, [0, 0, 0.6], kin, 60.0, "qp13")
        t6 = transition_point(before, after, [0, 0, 0.6], kin, 60.0, "qp6")
        assert np.all(A @ t13.point <= a + 1e-7)
        assert np.allclose(t6.point, t13.point, atol=1e-6)


def test_phases_must_differ_by_one_contact():
    rng = np.random.default_rng(10)
    four = flat_feet(rng, 4)
    with pytest.raises(ValueError):
        is_removal(four, four.without("e0").without("e1"))


def test_chained_transitions_move_from_one_to_the_next():
    pytest.importorskip("planner.centroidal.equilibrium")
    rng = np.random.default_rng(11)
    four = flat_feet(rng, 4)
    moved = surface_contact("e0", np.eye(3), four.contact("e0").translation + [0.1, 0, 0], 0.05, 0.03, 0.7)
    phases = [four, four.without("e0"), four.without("e0").with_contact(moved)]
    kin = [box([-0.5, -0.5, 0.4], [0.5, 0.5, 0.9])] * 3
    tr = chain_transitions(phases, [0.3, 0.3, 0.6], kin, 60.0)
    assert len(tr) == 2
    # the second is the nearest point to the first one: when the first is already
    # feasible for the second problem it does not move
    A, a = hull_region(phases[1])
    if np.all(A @ tr[0].point <= a + 1e-9):
        assert np.allclose(tr[1].point, tr[0].point, atol=1e-6)


def test_chained_transitions_kept_within_given_boxes_are_the_nearest_points_there():
    rng = np.random.default_rng(5)
    four = flat_feet(rng, 4)
    moved = surface_contact("e0", np.eye(3), four.contact("e0").translation + [0.1, 0, 0], 0.05, 0.03, 0.7)
    phases = [four, four.without("e0"), four.without("e0").with_contact(moved)]
    kin = [box([-0.5, -0.5, 0.4], [0.5, 0.5, 0.9])] * 3
    A, a = hull_region(phases[1])
    # a box deep in the three feet's hull (its Chebyshev centre, by scipy's LP)
    norms = np.linalg.norm(A[:, :2], axis=1)
    lp = linprog([0, 0, -1], A_ub=np.hstack([A[:, :2], norms[:, None]]), b_ub=a, bounds=[(None, None)] * 3)
    centre = np.r_[lp.x[:2], 0.6]
    half = 0.25 * lp.x[2]
    within = box(centre - half, centre + half)
    c_start = np.r_[centre[:2] + 1.0, 0.6]  # far outside the box
    tr = chain_transitions(phases, c_start, kin, 60.0, within=[within, within])
    samples = feasible_samples(A, a, within, n=40)  # the box lies inside the kinematic one
    for t in tr:
        assert within.contains(t.point, tol=1e-7) and np.all(A @ t.point <= a + 1e-7)
    # no sampled point of the box is nearer to where the COM came from than the first one
    d = np.linalg.norm(samples - c_start, axis=1).min()
    assert np.linalg.norm(tr[0].point - c_start) <= d + 1e-6


# ---------------------------------------------------------------- QP (13) by cutting planes


def test_cutting_planes_reach_the_support_hull_optimum_for_every_cost():
    rng = np.random.default_rng(11)
    heading = np.array([1.0, 0.4, 0.0])
    checked = 0
    for i in range(60):
        phase = flat_feet(rng, int(rng.integers(3, 7)))
        centre = phase.points().mean(axis=0)
        kin = box(centre + [-0.4, -0.4, 0.6], centre + [0.4, 0.4, 1.0])
        c_prev = centre + np.r_[rng.uniform(-0.8, 0.8, 2), 0.8]
        cost = [
            Cost(),
            Cost("lowest"),
            Cost("right", heading=heading),
            Cost("target", target=centre + np.r_[rng.uniform(-1, 1, 2), 0.7]),
        ][i % 4]
        A, a = hull_region(phase)
        ref = qp6(A, a, kin, c_prev, cost)
        got = qp13(*force_equality(phase), kin, c_prev, cost, method="cuts")
        assert got.backend == "daqp-cuts" and got.quasi_static == ref.quasi_static
        assert np.allclose(got.point, ref.point, atol=1e-8)
        checked += got.quasi_static
    assert checked > 40


def test_cutting_planes_report_forces_that_hold_the_weight_at_the_point():
    rng = np.random.default_rng(12)
    held = 0
    for _ in range(20):
        phase, kin, c_prev = random_problem(rng)
        G, D, d = force_equality(phase)
        for margin in (0.0, 0.01):
            t = qp13(G, D, d, kin, c_prev, margin=margin, method="cuts")
            direct = qp13(G, D, d, kin, c_prev, margin=margin, method="direct")
            assert t.backend == "daqp-cuts"
            assert np.allclose(t.point, direct.point, atol=1e-5)
            assert np.allclose(G @ t.forces, D @ t.point + d, atol=1e-9)
            if t.quasi_static:
                assert t.forces.min() >= -1e-9
                held += 1
    assert held > 10


def test_cutting_planes_and_the_direct_qp_agree_without_a_static_point():
    rng = np.random.default_rng(2)
    phase = flat_feet(rng, 4)
    kin = box([2.0, 2.0, 0.4], [2.5, 2.5, 0.8])
    cuts = qp13(*force_equality(phase), kin, [0, 0, 0.5], method="cuts")
    direct = qp13(*force_equality(phase), kin, [0, 0, 0.5], method="direct")
    assert cuts.backend == "daqp-cuts" and cuts.slack > 0.1
    assert cuts.slack == pytest.approx(direct.slack, abs=1e-6)
    assert np.allclose(cuts.point, direct.point, atol=1e-6)


def test_generators_that_do_not_span_the_wrenches_leave_qp13_to_the_direct_qp():
    # two point feet hold no moment about the line through them: no forces balance a COM
    # off that line, the force dual is unbounded there
    feet = Phase(
        tuple(point_contact(f"f{i}", np.eye(3), [0.0, y, 0.0], 0.7) for i, y in enumerate((-0.2, 0.2)))
    )
    kin = box([-0.3, -0.3, 0.5], [0.3, 0.3, 0.7])
    got = qp13(*force_equality(feet), kin, [0.2, 0.1, 0.6], method="cuts")
    direct = qp13(*force_equality(feet), kin, [0.2, 0.1, 0.6], method="direct")
    assert got.backend == "daqp"
    assert np.allclose(got.point, direct.point, atol=1e-9) and abs(got.point[0]) < 1e-6
