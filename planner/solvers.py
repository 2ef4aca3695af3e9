"""The one small QP/LP interface of the project.

Every optimisation in `planner/` goes through `solve_qp` / `solve_lp`:

    minimise    1/2 x' H x + g' x
    subject to  C x <= u,  E x = b,  lb <= x <= ub

Which backend solves which problem is decided in `pick_backend`, from
measurements in `twister bench` (active-set `daqp` for the tiny dense
problems of transition points and equilibrium checks, `proxsuite` where the
bench shows it wins).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import daqp
import numpy as np
import proxsuite

INF = 1e20  # a bound that stands for none: far beyond any variable here
# daqp's proximal weight for pure LPs (H = 0): exact optimum, any positive value works.
_LP_PROX = 1e-3
# solve_lp's default proximal term: a definite Hessian for every backend, for a bias of the
# optimum (~1e-6 relative seen on equilibrium LPs); 0 asks for the exact LP.
LP_REGULARISATION = 1e-9
# proxsuite's absolute accuracy: tighter costs iterations, looser stops farther from the optimum.
PROXSUITE_EPS_ABS = 1e-9
# The default infeasibility thresholds (1e-4) flagged feasible transition QPs as
# infeasible (~1 in 3 QP (13) on random problems); 1e-12 still detects true ones.
PROXSUITE_EPS_INFEASIBLE = 1e-12


@dataclass(frozen=True)
class QPResult:
    x: np.ndarray | None
    status: str  # "optimal", "infeasible", "max_iter", "error"
    objective: float
    backend: str
    # solve_stacked: one per bound, then per row; shared_lp: one per row (daqp's working set
    # is where they are non-zero)
    multipliers: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status == "optimal"


def pick_backend(n_vars: int, n_cons: int) -> str:
    # Measured (twister bench): daqp ~11 us vs proxsuite ~190 us on 4x76;
    # on 38-variable IK QPs daqp ~39 us vs proxsuite ~84 us.
    return "daqp"


def _as2d(M, n):
    if M is None:
        return np.zeros((0, n))
    M = np.asarray(M, dtype=float)
    return M.reshape(-1, n)


def _as1d(v):
    if v is None:
        return np.zeros(0)
    return np.asarray(v, dtype=float).ravel()


def solve_qp(
    H, g, C=None, u=None, E=None, b=None, lb=None, ub=None, backend: str | None = None, max_iter: int = 1000
) -> QPResult:
    H = np.asarray(H, dtype=float)
    n = H.shape[0]
    g = np.zeros(n) if g is None else np.asarray(g, dtype=float).ravel()
    C, u = _as2d(C, n), _as1d(u)
    E, b = _as2d(E, n), _as1d(b)
    if backend is None:
        backend = pick_backend(n, C.shape[0] + E.shape[0])
    if backend == "daqp":
        return _solve_daqp(H, g, C, u, E, b, lb, ub, max_iter)
    if backend == "proxsuite":
        return _solve_proxsuite(H, g, C, u, E, b, lb, ub, max_iter)
    raise ValueError(f"unknown QP backend {backend!r}")


def solve_lp(
    g,
    C=None,
    u=None,
    E=None,
    b=None,
    lb=None,
    ub=None,
    backend: str | None = None,
    max_iter: int = 1000,
    regularisation: float = LP_REGULARISATION,
) -> QPResult:
    """Linear programme, solved as a QP with a vanishing proximal term.

    The default term biases the optimum (~1e-6 relative seen on equilibrium LPs);
    `regularisation=0` solves the exact LP (daqp then runs its proximal-point iterations).
    """
    g = np.asarray(g, dtype=float).ravel()
    H = regularisation * np.eye(g.size)
    return solve_qp(H, g, C, u, E, b, lb, ub, backend=backend, max_iter=max_iter)


def shared_lp(
    n: int, C=None, u=None, E=None, b=None, max_iter: int = 1000
) -> Callable[[np.ndarray], QPResult]:
    """A solver of exact LPs (see solve_lp with regularisation=0) in n variables sharing these
    constraints, one call per cost vector: the constraint arrays are built once, which is
    most of the per-call time of a small LP. Its optimal results carry daqp's multipliers.
    daqp only."""
    C, u = _as2d(C, n), _as1d(u)
    E, b = _as2d(E, n), _as1d(b)
    A = np.ascontiguousarray(np.vstack([C, E]))
    bu = np.ascontiguousarray(np.concatenate([u, b]))
    bl = np.ascontiguousarray(np.concatenate([np.full(u.size, -INF), b]))
    sense = np.concatenate([np.zeros(u.size, dtype=np.int32), np.full(b.size, 5, dtype=np.int32)])
    H = np.zeros((n, n))

    def solve(g) -> QPResult:
        x, fval, flag, info = daqp.solve(
            H, np.ascontiguousarray(g, dtype=float), A, bu, bl, sense, iter_limit=max_iter, eps_prox=_LP_PROX
        )
        if flag >= 1:
            return QPResult(np.asarray(x), "optimal", float(fval), "daqp", np.asarray(info["lam"]))
        status = {-1: "infeasible", -3: "max_iter"}.get(flag, "error")
        return QPResult(None, status, float("nan"), "daqp")

    return solve


def solve_lps(costs, C=None, u=None, E=None, b=None, max_iter: int = 1000) -> list[QPResult]:
    """shared_lp's LPs, one per row of `costs`."""
    costs = np.atleast_2d(np.asarray(costs, dtype=float))
    solve = shared_lp(costs.shape[1], C, u, E, b, max_iter)
    return [solve(g) for g in costs]


def solve_stacked(H, g, A, upper, lower, sense, lp: bool = False, max_iter: int = 1000) -> QPResult:
    """The lean path for small problems solved many times over (cutting planes): the
    constraints already in daqp's layout, built once by the caller: `upper` / `lower` hold
    one entry per variable (simple bounds) then one per row of A, `sense` 0 for an
    inequality and 5 for an equality (int32), every array C-contiguous. `lp` solves the exact
    LP of a zero H. daqp only; the result carries the multipliers."""
    x, fval, flag, info = daqp.solve(
        H, g, A, upper, lower, sense, iter_limit=max_iter, eps_prox=_LP_PROX if lp else 0.0
    )
    if flag >= 1:
        return QPResult(np.asarray(x), "optimal", float(fval), "daqp", np.asarray(info["lam"]))
    status = {-1: "infeasible", -3: "max_iter"}.get(flag, "error")
    return QPResult(None, status, float("nan"), "daqp")


def _solve_daqp(H, g, C, u, E, b, lb, ub, max_iter) -> QPResult:
    n = H.shape[0]
    rows = [C, E]
    A = np.vstack(rows) if (C.size or E.size) else np.zeros((0, n))
    bu = np.concatenate([u, b])
    bl = np.concatenate([np.full(u.size, -INF), b])
    sense = np.concatenate([np.zeros(u.size, dtype=np.int32), np.full(b.size, 5, dtype=np.int32)])
    if lb is not None or ub is not None:
        lbv = np.full(n, -INF) if lb is None else np.asarray(lb, dtype=float).ravel()
        ubv = np.full(n, INF) if ub is None else np.asarray(ub, dtype=float).ravel()
        bu = np.concatenate([ubv, bu])
        bl = np.concatenate([lbv, bl])
        sense = np.concatenate([np.zeros(n, dtype=np.int32), sense])
    x, fval, flag, _info = daqp.solve(
        np.ascontiguousarray(H),
        np.ascontiguousarray(g),
        np.ascontiguousarray(A),
        np.ascontiguousarray(bu),
        np.ascontiguousarray(bl),
        sense,
        iter_limit=max_iter,
        eps_prox=-1 if H.any() else _LP_PROX,
    )
    if flag >= 1:
        return QPResult(np.asarray(x), "optimal", float(fval), "daqp")
    status = {-1: "infeasible", -3: "max_iter"}.get(flag, "error")
    return QPResult(None, status, float("nan"), "daqp")


def _solve_proxsuite(H, g, C, u, E, b, lb, ub, max_iter) -> QPResult:
    n = H.shape[0]
    qp = proxsuite.proxqp.dense.QP(n, E.shape[0], C.shape[0], lb is not None or ub is not None)
    qp.settings.max_iter = max_iter
    qp.settings.eps_abs = PROXSUITE_EPS_ABS
    qp.settings.eps_primal_inf = PROXSUITE_EPS_INFEASIBLE
    qp.settings.eps_dual_inf = PROXSUITE_EPS_INFEASIBLE
    qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
    box = {}
    if lb is not None or ub is not None:
        box = {
            "l_box": np.full(n, -INF) if lb is None else np.asarray(lb, dtype=float),
            "u_box": np.full(n, INF) if ub is None else np.asarray(ub, dtype=float),
        }
    qp.init(
        H,
        g,
        E if E.size else None,
        b if b.size else None,
        C if C.size else None,
        np.full(u.size, -INF) if u.size else None,
        u if u.size else None,
        **box,
    )
    qp.solve()
    st = qp.results.info.status
    S = proxsuite.proxqp.QPSolverOutput
    if st == S.PROXQP_SOLVED:
        return QPResult(np.array(qp.results.x), "optimal", float(qp.results.info.objValue), "proxsuite")
    if st in (S.PROXQP_PRIMAL_INFEASIBLE, S.PROXQP_DUAL_INFEASIBLE):
        return QPResult(None, "infeasible", float("nan"), "proxsuite")
    if st == S.PROXQP_MAX_ITER_REACHED:
        return QPResult(None, "max_iter", float("nan"), "proxsuite")
    return QPResult(None, "error", float("nan"), "proxsuite")
