from math import comb

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from planner.centroidal.bezier import (
    Bezier,
    State,
    attractor_curve,
    boundary_points,
    one_attractor_curve,
    prefix_points,
    segment,
    split_points,
    suffix_points,
    two_attractor_curve,
)


def power_basis(points, T):
    """The curve as 3 exact polynomials in real time t, built independently of the module."""
    n = points.shape[0] - 1
    x = Polynomial([0.0, 1.0 / T])  # u = t / T
    polys = []
    for d in range(3):
        p = Polynomial([0.0])
        for k in range(n + 1):
            p = p + comb(n, k) * x ** k * (1 - x) ** (n - k) * points[k, d]
        polys.append(p)
    return polys


def exact(polys, t, order=0):
    return np.array([p.deriv(order)(t) if order else p(t) for p in polys])


def random_state(rng):
    return State(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))


def test_evaluation_and_derivatives_match_the_power_basis():
    rng = np.random.default_rng(0)
    for n in (1, 5, 6, 7, 9):
        T = rng.uniform(0.2, 3.0)
        curve = Bezier(rng.normal(size=(n + 1, 3)), T)
        polys = power_basis(curve.points, T)
        ts = rng.uniform(0, T, 7)
        for order, got in ((0, curve(ts)), (1, curve.velocity(ts)), (2, curve.acceleration(ts))):
            want = np.array([exact(polys, t, order) for t in ts])
            assert np.allclose(got, want, atol=1e-9 * (1 + np.abs(want).max()))


@pytest.mark.parametrize("degree", [5, 6, 7, 8])
def test_boundary_points_fix_position_velocity_acceleration_at_both_ends(degree):
    rng = np.random.default_rng(degree)
    for _ in range(20):
        T = rng.uniform(0.1, 5.0)
        a, b = random_state(rng), random_state(rng)
        head, tail = boundary_points(degree, T, a, b)
        middle = rng.normal(size=(degree + 1 - 6, 3))
        polys = power_basis(np.vstack([head, middle, tail]), T)
        for t, s in ((0.0, a), (T, b)):
            assert np.allclose(exact(polys, t, 0), s.position, atol=1e-9)
            assert np.allclose(exact(polys, t, 1), s.velocity, atol=1e-9)
            assert np.allclose(exact(polys, t, 2), s.acceleration, atol=1e-9)


def test_attractor_curves_have_the_papers_degrees_and_control_points():
    rng = np.random.default_rng(1)
    a, b = random_state(rng), random_state(rng)
    c1, c2 = rng.normal(size=3), rng.normal(size=3)
    one = one_attractor_curve(a, b, c1, 1.3)
    two = two_attractor_curve(a, b, c1, c2, 1.3)
    assert one.degree == 6 and np.array_equal(one.points[3], c1)
    assert two.degree == 7 and np.array_equal(two.points[3], c1) and np.array_equal(two.points[4], c2)
    for curve in (one, two):
        assert np.allclose(curve.velocity(0.0), a.velocity, atol=1e-9)
        assert np.allclose(curve.acceleration(1.3), b.acceleration, atol=1e-9)


def test_boundary_conditions_need_degree_five():
    s = State.at_rest(np.zeros(3))
    with pytest.raises(ValueError):
        boundary_points(4, 1.0, s, s)


def test_split_halves_retrace_the_curve_with_real_time():
    rng = np.random.default_rng(2)
    curve = Bezier(rng.normal(size=(8, 3)), 2.0)
    for u in (0.1, 0.5, 0.77):
        left, right = curve.split(u)
        assert left.duration == pytest.approx(2.0 * u) and right.duration == pytest.approx(2.0 * (1 - u))
        tl = np.linspace(0, left.duration, 9)
        tr = np.linspace(0, right.duration, 9)
        assert np.allclose(left(tl), curve(tl), atol=1e-12)
        assert np.allclose(right(tr), curve(tr + left.duration), atol=1e-12)
        assert np.allclose(right.velocity(tr), curve.velocity(tr + left.duration), atol=1e-9)
        assert np.allclose(right.acceleration(tr), curve.acceleration(tr + left.duration), atol=1e-8)


def test_vectorised_sub_curve_points_equal_the_de_casteljau_split():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(7, 3))
    us = np.array([0.0, 0.2, 0.6, 1.0])
    pre, suf = prefix_points(P, us), suffix_points(P, us)
    for i, u in enumerate(us):
        left, right = split_points(P, u)
        assert np.allclose(pre[i], left, atol=1e-12)
        assert np.allclose(suf[i], right, atol=1e-12)


def test_rest_to_rest_segment_is_the_quintic_smoothstep():
    a, b = np.array([0.0, 1.0, 2.0]), np.array([1.0, -1.0, 0.5])
    seg = segment(a, b, 2.0)
    t = np.linspace(0, 2, 11)
    u = t / 2
    s = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5
    assert np.allclose(seg(t), a + s[:, None] * (b - a), atol=1e-12)
    assert np.allclose(seg.velocity([0.0, 2.0]), 0.0) and np.allclose(seg.acceleration([0.0, 2.0]), 0.0)


def test_curve_stays_in_the_convex_hull_of_its_control_points():
    # the property every kinematic guarantee rests on: a face of a box holding the
    # control points also holds the curve
    rng = np.random.default_rng(4)
    for _ in range(20):
        P = rng.uniform(-1, 1, size=(8, 3))
        c = Bezier(P, 1.0)(np.linspace(0, 1, 200))
        assert np.all(c.min(axis=0) >= P.min(axis=0) - 1e-12)
        assert np.all(c.max(axis=0) <= P.max(axis=0) + 1e-12)


def test_non_positive_duration_is_rejected():
    with pytest.raises(ValueError):
        Bezier(np.zeros((6, 3)), 0.0)
    with pytest.raises(ValueError):
        attractor_curve(State.at_rest(np.zeros(3)), State.at_rest(np.ones(3)), np.zeros((1, 3)), -1.0)
