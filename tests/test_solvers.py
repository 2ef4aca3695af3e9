import numpy as np
import pytest
from scipy.optimize import linprog

from planner.solvers import solve_lp, solve_qp


def _random_feasible_qp(rng, n, m):
    x0 = rng.normal(size=n)
    C = rng.normal(size=(m, n))
    u = C @ x0 + rng.uniform(0.01, 1.0, size=m)
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    g = rng.normal(size=n)
    return H, g, C, u


@pytest.mark.parametrize("backend", ["daqp", "proxsuite"])
def test_qp_solution_satisfies_kkt_conditions(backend):
    rng = np.random.default_rng(1)
    for _ in range(50):
        H, g, C, u = _random_feasible_qp(rng, 4, 30)
        r = solve_qp(H, g, C, u, backend=backend)
        assert r.ok
        x = r.x
        assert np.all(C @ x <= u + 1e-7)
        # KKT: -(Hx+g) lies in the cone of the active constraint normals (NNLS residual ~ 0)
        active = np.abs(C @ x - u) < 1e-5
        grad = H @ x + g
        if active.any():
            from scipy.optimize import nnls
            lam, res = nnls(C[active].T, -grad)
            assert res < 1e-5
        else:
            assert np.linalg.norm(grad) < 1e-6


def test_backends_agree_with_equalities_and_bounds():
    rng = np.random.default_rng(2)
    for _ in range(30):
        H, g, C, u = _random_feasible_qp(rng, 6, 20)
        E = rng.normal(size=(2, 6))
        b = E @ np.linalg.lstsq(C, u - 1.0, rcond=None)[0]
        xd = solve_qp(H, g, C, u, E, b, lb=-50 * np.ones(6), ub=50 * np.ones(6), backend="daqp")
        xp = solve_qp(H, g, C, u, E, b, lb=-50 * np.ones(6), ub=50 * np.ones(6), backend="proxsuite")
        if xd.ok and xp.ok:
            assert np.allclose(xd.x, xp.x, atol=1e-5)
            assert np.allclose(E @ xd.x, b, atol=1e-8)


@pytest.mark.parametrize("backend", ["daqp", "proxsuite"])
def test_infeasible_problem_is_reported_not_solved(backend):
    C = np.array([[1.0, 0.0], [-1.0, 0.0]])
    r = solve_qp(np.eye(2), np.zeros(2), C, [-1.0, -1.0], backend=backend)
    assert not r.ok and r.x is None


def test_lp_matches_scipy_highs():
    rng = np.random.default_rng(3)
    for _ in range(30):
        _, g, C, u = _random_feasible_qp(rng, 3, 25)
        ref = linprog(g, A_ub=C, b_ub=u, bounds=[(-5, 5)] * 3, method="highs")
        r = solve_lp(g, C, u, lb=-5 * np.ones(3), ub=5 * np.ones(3))
        assert r.ok
        assert abs(g @ r.x - ref.fun) < 1e-5 * max(1.0, abs(ref.fun))
