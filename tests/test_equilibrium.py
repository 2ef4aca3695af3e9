"""Static and dynamic equilibrium, checked against facts that do not come from the module.

Independent references used here: scipy's ConvexHull (flat feet), scipy's HiGHS on a
Newton-Euler system written out below in newtons (no scaling, COM kept as a variable),
the ZMP criterion for flat feet, and the authors' C++ library as an oracle.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from planner.bench.equilibrium import hpp_case, random_phase
from planner.centroidal import equilibrium as eq
from planner.centroidal.contacts import Phase, point_contact, surface_contact
from planner.centroidal.settings import CLIP_HALF_SIZE
from tests.oracles import hpp_or_skip

MASS = 75.0
g = np.array([0.0, 0.0, -9.81])


def yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tilt(axis, angle):
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(np.asarray(axis, float) * angle).as_matrix()


def flat_phase(rng, n, height=0.0, friction=2.0):
    cs = []
    for i in range(n):
        pos = [*rng.uniform(-0.6, 0.6, 2), height]
        cs.append(surface_contact(f"e{i}", yaw(rng.uniform(0, 2 * np.pi)), pos,
                                  rng.uniform(0.03, 0.15), rng.uniform(0.02, 0.1), friction))
    return Phase(tuple(cs))


def mixed_phase(rng, n, max_tilt_deg=45.0):
    """Surface and point contacts, any yaw of the friction pyramid, non-coplanar."""
    cs = []
    for i in range(n):
        axis = np.r_[rng.normal(size=2), 0.0]
        R = (tilt(axis / np.linalg.norm(axis), np.deg2rad(rng.uniform(0, max_tilt_deg)))
             @ yaw(rng.uniform(0, 2 * np.pi)))
        pos = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 0.5])
        mu = rng.uniform(0.5, 1.0)
        if rng.random() < 0.3:
            cs.append(point_contact(f"e{i}", R, pos, mu))
        else:
            cs.append(surface_contact(f"e{i}", R, pos, rng.uniform(0.03, 0.12), rng.uniform(0.02, 0.08), mu))
    return Phase(tuple(cs))


# --- an independent force formulation: Newton-Euler in newtons, COM as LP variables ----

def newton_euler_rows(phase, mass, acc=np.zeros(3)):  # noqa: B008 - read only, never mutated
    """Rows of  sum f = m (acc - g),  sum p x f - m c x (acc - g) = 0  over x = [lambda, c]."""
    cols_f, cols_m = [], []
    for contact in phase.contacts:
        mu = contact.friction
        for p in contact.points:
            for k in range(4):
                a = k * np.pi / 2
                ray = contact.rotation @ np.array([mu * np.cos(a), mu * np.sin(a), 1.0])
                ray /= np.linalg.norm(ray)
                cols_f.append(ray)
                cols_m.append(np.cross(p, ray))
    F = np.array(cols_f).T
    M = np.array(cols_m).T
    total = mass * (np.asarray(acc, float) - g)
    # c x total is linear in c: column k is e_k x total.
    C = -np.column_stack([np.cross(e, total) for e in np.eye(3)])
    E = np.block([[F, np.zeros((3, 3))], [M, C]])
    b = np.concatenate([total, np.zeros(3)])
    return E, b


def highs_extreme_com(phase, direction, z=0.9):
    """max direction . c_xy over statically feasible COMs at height z (None: unbounded/empty)."""
    E, b = newton_euler_rows(phase, MASS)
    nf = E.shape[1] - 3
    cost = np.zeros(nf + 3)
    cost[nf:nf + 2] = -np.asarray(direction, float)
    bounds = [(0, None)] * nf + [(None, None), (None, None), (z, z)]
    res = linprog(cost, A_eq=E, b_eq=b, bounds=bounds, method="highs")
    return (-res.fun, res.x[nf:nf + 2]) if res.status == 0 else (None, res.status)


def highs_feasible(phase, com, acc=np.zeros(3), mass=MASS):  # noqa: B008 - read only
    E, b = newton_euler_rows(phase, mass, acc)
    nf = E.shape[1] - 3
    bounds = [(0, None)] * nf + [(float(v), float(v)) for v in com]
    res = linprog(np.zeros(nf + 3), A_eq=E, b_eq=b, bounds=bounds, method="highs")
    return res.status == 0


def highs_robustness(phase, com, acc=np.zeros(3), mass=MASS, cap=None):  # noqa: B008 - read only
    """HiGHS on max t such that every ray weight >= t m|g| (the robustness the module
    documents), for a COM accelerating at acc; t at most `cap` when given."""
    E, _ = newton_euler_rows(phase, mass)
    E = E[:, :-3]
    total = mass * (np.asarray(acc, float) - g)
    rhs = np.concatenate([total, np.cross(com, total)])
    # weights = free part (>= 0) + t m|g|, so t multiplies the row sums.
    A = np.hstack([E, (E.sum(axis=1) * mass * 9.81)[:, None]])
    return linprog(np.r_[np.zeros(E.shape[1]), -1.0], A_eq=A, b_eq=rhs,
                   bounds=[(0, None)] * E.shape[1] + [(None, cap)], method="highs")


def highs_margin(phase, com, mass=MASS):
    res = highs_robustness(phase, com, mass=mass)
    assert res.status == 0
    return -res.fun


def boundary_distance(region, xy):
    """Signed distance-like value: max over rows of A c - a (rows are unit normals)."""
    return np.max(region.A[:, :2] @ np.asarray(xy).T - region.a[:, None], axis=0)


# --- (1) flat feet: the region is the convex hull of the contact points -----------------

def test_flat_coplanar_high_friction_region_is_convex_hull_of_contact_points():
    rng = np.random.default_rng(0)
    for trial in range(40):
        phase = flat_phase(rng, 1 + trial % 4, height=rng.uniform(-0.5, 0.5))
        region = eq.support_region(phase, MASS)
        hull = ConvexHull(phase.points()[:, :2])
        expected = hull.points[hull.vertices]
        assert abs(ConvexHull(region.vertices).volume - hull.volume) < 1e-9
        assert len(region.vertices) == len(expected)
        for v in expected:
            assert np.min(np.linalg.norm(region.vertices - v, axis=1)) < 1e-9
        # counter-clockwise, as documented
        e = np.roll(region.vertices, -1, axis=0) - region.vertices
        assert np.all(e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0] > 0)


def test_region_is_a_vertical_prism_independent_of_mass_and_com_height():
    rng = np.random.default_rng(1)
    phase = random_phase(rng, 3)
    r1, r2 = eq.support_region(phase, 30.0), eq.support_region(phase, 120.0)
    assert np.allclose(r1.vertices, r2.vertices)
    assert np.all(r1.A[:, 2] == 0.0)
    inside = np.r_[r1.vertices.mean(axis=0), 0.0]
    for z in (-3.0, 0.5, 40.0):
        assert highs_feasible(phase, inside + [0, 0, z])


# --- (2) region and point check classify thousands of COMs alike ------------------------

def test_region_and_point_check_classify_random_coms_alike():
    rng = np.random.default_rng(2)
    compared = disagree = 0
    for trial in range(16):
        phase = (random_phase if trial % 2 else mixed_phase)(rng, 1 + trial % 6)
        region = eq.support_region(phase, MASS)
        pts = phase.points()
        lo, hi = pts[:, :2].min(axis=0) - 0.3, pts[:, :2].max(axis=0) + 0.3
        xy = rng.uniform(lo, hi, size=(300, 2))
        if not region.empty:
            # Put a third of the samples just around the boundary, where mistakes show.
            k = rng.integers(len(region.vertices), size=100)
            xy[:100] = region.vertices[k] + rng.normal(scale=0.01, size=(100, 2))
        dist = boundary_distance(region, xy) if not region.empty else np.full(len(xy), 1.0)
        for p, d in zip(xy, dist):
            if abs(d) < 1e-6:
                continue    # tolerance band at the boundary
            com = np.r_[p, 1.0]
            compared += 1
            disagree += region.contains(com) != eq.is_static(phase, com, MASS)
    assert compared > 3000
    assert disagree == 0


# --- (3) inequality form vs force form, non-coplanar -----------------------------------

def test_region_support_function_matches_independent_force_lp_on_noncoplanar_phases():
    rng = np.random.default_rng(3)
    checked = 0
    for trial in range(30):
        phase = (random_phase if trial % 2 else mixed_phase)(rng, 1 + trial % 6)
        region = eq.support_region(phase, MASS)
        for ang in np.linspace(0, 2 * np.pi, 7, endpoint=False):
            d = np.array([np.cos(ang), np.sin(ang)])
            ref, _ = highs_extreme_com(phase, d)
            if region.empty:
                assert ref is None
                continue
            assert ref is not None
            assert abs(np.max(region.vertices @ d) - ref) < 1e-6
            checked += 1
    assert checked > 100


def test_one_tilted_contact_region_is_its_sole_seen_from_above_when_its_pyramid_holds_gravity():
    # the closed form (support_region's shortcut for one contact) against the force LP
    rng = np.random.default_rng(11)
    seen = {"empty": 0, "held": 0}
    for _ in range(60):
        phase = random_phase(rng, 1, max_tilt_deg=70.0)
        region = eq.support_region(phase, MASS)
        seen["empty" if region.empty else "held"] += 1
        if not region.empty:
            sole = ConvexHull(phase.points()[:, :2])
            assert abs(ConvexHull(region.vertices).volume - sole.volume) < 1e-9
        for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            d = np.array([np.cos(ang), np.sin(ang)])
            ref, _ = highs_extreme_com(phase, d)
            assert (ref is None) == region.empty
            if ref is not None:
                assert abs(np.max(region.vertices @ d) - ref) < 1e-6
    assert min(seen.values()) >= 10   # both cases met


def test_contacts_on_one_level_plane_give_the_hull_whatever_their_friction():
    rng = np.random.default_rng(12)
    for trial in range(20):
        phase = flat_phase(rng, 2 + trial % 4, height=0.3, friction=rng.uniform(0.05, 0.3))
        region = eq.support_region(phase, MASS)
        for ang in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            d = np.array([np.cos(ang), np.sin(ang)])
            ref, _ = highs_extreme_com(phase, d)
            assert ref is not None and abs(np.max(region.vertices @ d) - ref) < 1e-6


def test_region_vertices_are_feasible_and_just_outside_is_not():
    rng = np.random.default_rng(4)
    for trial in range(10):
        phase = random_phase(rng, 2 + trial % 5)
        region = eq.support_region(phase, MASS)
        if region.empty:
            continue
        centre = region.vertices.mean(axis=0)
        for v in region.vertices[:8]:
            out = v + 1e-4 * (v - centre) / np.linalg.norm(v - centre)
            inn = v - 1e-4 * (v - centre) / np.linalg.norm(v - centre)
            assert highs_feasible(phase, np.r_[inn, 0.7])
            assert not highs_feasible(phase, np.r_[out, 0.7])


def test_wrench_equality_is_newton_euler_in_units_of_body_weight():
    rng = np.random.default_rng(12)
    checked = 0
    for trial in range(12):
        phase = mixed_phase(rng, 1 + trial % 5)
        G, D, d = eq.wrench_equality(phase, MASS)
        E, b = newton_euler_rows(phase, MASS)
        nf = E.shape[1] - 3
        pts = phase.points()
        for _ in range(5):
            com = np.r_[rng.uniform(pts[:, :2].min(0) - 0.1, pts[:, :2].max(0) + 0.1), 0.8]
            ref = linprog(np.zeros(nf), A_eq=E[:, :nf], b_eq=b - E[:, nf:] @ com,
                          bounds=[(0, None)] * nf, method="highs")
            ours = linprog(np.zeros(nf), A_eq=G, b_eq=D @ com + d, bounds=[(0, None)] * nf,
                           method="highs")
            assert (ref.status == 0) == (ours.status == 0)
            if ref.status == 0:
                # The same forces, measured in body weights, satisfy eq (12).
                assert np.allclose(G @ (ref.x / (MASS * 9.81)), D @ com + d, atol=1e-9)
                checked += 1
    assert checked > 10


def test_static_margin_equals_independent_robustness_lp():
    rng = np.random.default_rng(5)
    for trial in range(12):
        phase = random_phase(rng, 1 + trial % 6)
        pts = phase.points()
        for _ in range(8):
            com = np.r_[rng.uniform(pts[:, :2].min(0), pts[:, :2].max(0)), 1.0]
            ours = eq.static_margin(phase, com, MASS)
            ref = highs_margin(phase, com)
            assert abs(ours - ref) < 1e-6


def test_margin_region_holds_exactly_the_coms_with_that_margin():
    rng = np.random.default_rng(6)
    for trial in range(6):
        phase = random_phase(rng, 2 + trial % 4)
        base = eq.support_region(phase, MASS)
        if base.empty:
            continue
        centre = np.r_[base.vertices.mean(axis=0), 1.0]
        target = 0.5 * eq.static_margin(phase, centre, MASS)
        region = eq.support_region(phase, MASS, margin=target)
        assert not region.empty
        for v in region.vertices:
            assert abs(highs_margin(phase, np.r_[v, 1.0]) - target) < 1e-6
        assert ConvexHull(region.vertices).volume < ConvexHull(base.vertices).volume


# --- degenerate phases --------------------------------------------------------------------

def test_steep_low_friction_contact_gives_empty_region_without_crashing():
    phase = Phase((surface_contact("lf", tilt([1, 0, 0], np.deg2rad(50)), [0, 0, 0], 0.1, 0.05, 0.3),))
    region = eq.support_region(phase, MASS)
    assert region.empty and region.vertices.shape == (0, 2)
    assert not region.contains([0.0, 0.0, 1.0])
    assert not eq.is_static(phase, [0.0, 0.0, 1.0], MASS)
    assert not highs_feasible(phase, [0.0, 0.0, 1.0])


def test_empty_phase_holds_nothing():
    region = eq.support_region(Phase(()), MASS)
    assert region.empty and not region.contains([0, 0, 0])
    assert eq.static_margin(Phase(()), [0, 0, 1], MASS) == -np.inf


def test_single_point_contact_holds_the_com_only_straight_above_it():
    phase = Phase((point_contact("lf", np.eye(3), [0.3, -0.2, 0.1], 0.7),))
    region = eq.support_region(phase, MASS)
    assert len(region.vertices) == 1 and np.allclose(region.vertices[0], [0.3, -0.2])
    assert region.contains([0.3, -0.2, 2.0], tol=1e-9)
    assert not region.contains([0.301, -0.2, 2.0])
    assert eq.is_static(phase, [0.3, -0.2, 2.0], MASS)
    assert not eq.is_static(phase, [0.31, -0.2, 2.0], MASS)


def test_two_facing_walls_give_an_unbounded_region_clipped_to_a_box():
    # A chimney: squeezing both walls yields any moment, so the COM can be anywhere.
    R_left = tilt([0, 1, 0], np.pi / 2)      # normal +x
    R_right = tilt([0, 1, 0], -np.pi / 2)    # normal -x
    phase = Phase((surface_contact("lh", R_left, [-0.5, 0, 1.0], 0.1, 0.1, 1.0),
                   surface_contact("rh", R_right, [0.5, 0, 1.0], 0.1, 0.1, 1.0)))
    far = [20.0, -15.0, 1.0]
    assert highs_feasible(phase, far)
    region = eq.support_region(phase, MASS)
    assert region.clipped
    assert region.contains(far)
    assert np.max(np.abs(region.vertices)) >= CLIP_HALF_SIZE - 1.0
    assert eq.is_static(phase, far, MASS)


# --- (4) dynamic check: physical invariants ---------------------------------------------

def test_static_check_equals_dynamic_check_at_zero_acceleration():
    rng = np.random.default_rng(7)
    for trial in range(6):
        phase = random_phase(rng, 1 + trial)
        pts = phase.points()
        for _ in range(20):
            com = np.r_[rng.uniform(pts[:, :2].min(0) - 0.2, pts[:, :2].max(0) + 0.2), 1.0]
            s = eq.static_margin(phase, com, MASS)
            d = eq.dynamic_margin(phase, com, np.zeros(3), MASS, angular_momentum_rate=np.zeros(3))
            assert s == pytest.approx(d, abs=1e-12) or (np.isinf(s) and s == d)


def _in_hull(hull, xy, band):
    eqs = hull.equations           # unit outward normals: n.x + off <= 0 inside
    dist = np.max(eqs[:, :2] @ xy + eqs[:, 2])
    return None if abs(dist) < band else dist < 0


def test_flat_feet_accelerating_com_is_feasible_iff_zmp_in_hull():
    rng = np.random.default_rng(8)
    compared = 0
    for trial in range(6):
        phase = flat_phase(rng, 1 + trial % 3, height=0.0, friction=5.0)
        hull = ConvexHull(phase.points()[:, :2])
        samples = []
        for _ in range(150):
            c = np.r_[rng.uniform(-0.8, 0.8, 2), rng.uniform(0.5, 1.2)]
            a = np.r_[rng.uniform(-3, 3, 2), rng.uniform(-4, 4)]
            L = rng.normal(scale=10.0, size=3) if rng.random() < 0.5 else np.zeros(3)
            fz = a[2] + 9.81
            zmp = c[:2] - c[2] / fz * a[:2] + np.array([-L[1], L[0]]) / (MASS * fz)
            samples.append((c, a, L, _in_hull(hull, zmp, 1e-6)))
        coms = np.array([s[0] for s in samples])
        accs = np.array([s[1] for s in samples])
        Ls = np.array([s[2] for s in samples])
        batch = eq.dynamic_margins(phase, coms, accs, MASS, angular_momentum_rates=Ls)
        for (c, a, L, expected), m in zip(samples, batch):
            if expected is None:
                continue
            compared += 1
            assert eq.is_dynamically_feasible(phase, c, a, MASS, angular_momentum_rate=L) == expected
            assert (m >= -1e-9) == expected
    assert compared > 800


def highs_dynamic_margin(phase, com, acc):
    """-inf where no forces balance the COM, inf where the contacts can squeeze without
    bound (t capped far beyond any real margin)."""
    res = highs_robustness(phase, com, acc, cap=1e3)
    if res.status == 2:
        return -np.inf
    assert res.status == 0
    return np.inf if -res.fun > 1e2 else -res.fun


def test_margins_along_smooth_curves_equal_one_independent_lp_per_sample():
    # a batch along a curve takes one LP per optimal vertex of the dual and proves the rest
    # optimal from it: every sample's margin must still be the LP's, feasible or not
    rng = np.random.default_rng(12)
    compared = signs = 0
    for trial in range(8):
        phase = random_phase(rng, 1 + trial % 4)
        pts = phase.points()
        t = np.linspace(0.0, 1.0, 60)[:, None]
        a, b = (np.r_[rng.uniform(pts[:, :2].min(0) - 0.2, pts[:, :2].max(0) + 0.2), 0.9] for _ in range(2))
        coms = a + (b - a) * (3 * t**2 - 2 * t**3) + np.r_[0.0, 0.0, 0.1] * np.sin(np.pi * t)
        accs = (b - a) * (6 - 12 * t) * rng.uniform(0.5, 3.0) + np.r_[0.0, 0.0, -0.5] * np.sin(np.pi * t)
        batch = eq.dynamic_margins(phase, coms, accs, MASS)
        for c, acc, m in zip(coms, accs, batch):
            ref = highs_dynamic_margin(phase, c, acc)
            assert (m == ref) if np.isinf(ref) else abs(m - ref) < 1e-6, (trial, m, ref)
            compared += 1
            signs += (m >= 0) != (batch[0] >= 0)
    assert compared == 480 and signs > 20  # both sides of the boundary are on the curves


def test_contacts_only_push_so_falling_faster_than_gravity_is_never_feasible():
    rng = np.random.default_rng(9)
    phase = flat_phase(rng, 2)
    region = eq.support_region(phase, MASS)
    com = np.r_[region.vertices.mean(axis=0), 0.9]
    assert eq.is_dynamically_feasible(phase, com, [0, 0, 3.0], MASS)
    assert not eq.is_dynamically_feasible(phase, com, [0, 0, -12.0], MASS)
    assert not highs_feasible(phase, com, acc=np.array([0, 0, -12.0]))


def test_friction_limits_horizontal_acceleration_on_flat_feet():
    # Centred COM, ZMP kept in the hull by a low COM; only friction can fail.
    phase = Phase((surface_contact("lf", np.eye(3), [0, 0, 0], 0.2, 0.2, 0.5),))
    com = [0.0, 0.0, 0.01]
    mu_axis = 0.5   # the pyramid's rays lie along x and y: |f_x| <= mu f_z exactly
    assert eq.is_dynamically_feasible(phase, com, [0.95 * mu_axis * 9.81, 0, 0], MASS)
    assert not eq.is_dynamically_feasible(phase, com, [1.05 * mu_axis * 9.81, 0, 0], MASS)


# --- (5) the authors' C++ library as an oracle ------------------------------------------

def test_oracle_hpp_centroidal_dynamics_classifies_random_coms_like_us():
    rng = np.random.default_rng(10)
    phases, coms, regions = [], [], []
    for trial in range(12):
        phase = random_phase(rng, 1 + trial % 6)
        pts = phase.points()
        xy = rng.uniform(pts[:, :2].min(0) - 0.3, pts[:, :2].max(0) + 0.3, size=(200, 2))
        phases.append(phase)
        coms.append(np.column_stack([xy, np.full(len(xy), 1.0)]))
        regions.append(eq.support_region(phase, MASS))
    cases = [dict(hpp_case(p), coms=c.tolist()) for p, c in zip(phases, coms)]
    out = hpp_or_skip(cases, ["classify"], MASS)
    compared = 0
    for region, _phase, cs, res in zip(regions, phases, coms, out):
        if not res["region_ok"]:
            continue   # cddlib gave up on this one
        dist = boundary_distance(region, cs[:, :2]) if not region.empty else np.ones(len(cs))
        for c, d, theirs in zip(cs, dist, res["inside"]):
            if abs(d) < 1e-3:
                continue   # the library perturbs cdd input on numerical trouble
            compared += 1
            assert region.contains(c) == theirs
    assert compared > 1500


def test_oracle_hpp_centroidal_dynamics_robustness_matches_our_margin():
    rng = np.random.default_rng(11)
    phases, coms = [], []
    for trial in range(6):
        phase = random_phase(rng, 1 + trial)
        pts = phase.points()
        xy = rng.uniform(pts[:, :2].min(0), pts[:, :2].max(0), size=(10, 2))
        phases.append(phase)
        coms.append(np.column_stack([xy, np.full(len(xy), 1.0)]))
    cases = [dict(hpp_case(p), coms=c.tolist()) for p, c in zip(phases, coms)]
    out = hpp_or_skip(cases, ["robustness"], MASS)
    compared = 0
    for phase, cs, res in zip(phases, coms, out):
        alpha = np.arctan(phase.contacts[0].friction)
        # The library reports b0 (newtons) times |sum of rays x first ray| = 4 cos a sin a.
        to_ours = 1.0 / (4 * np.cos(alpha) * np.sin(alpha) * MASS * 9.81)
        for c, (status, rob) in zip(cs, res["robustness"]):
            if status != "LP_STATUS_OPTIMAL":
                continue
            compared += 1
            assert eq.static_margin(phase, c, MASS) == pytest.approx(rob * to_ours, abs=1e-6)
    assert compared > 40
