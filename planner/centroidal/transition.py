"""Transition points between two consecutive contact phases (paper section 5.1).

A transition point is equilibrium-feasible for the phase with fewer contacts and
kinematically feasible for the phase with more contacts. Two equivalent formulations:

- QP (6), variables [c, s]: support-region inequalities A c - s <= a, kinematic K c <= k;
- QP (13), variables [c, beta, s]: force equality G beta = D c + d, beta + s >= 0, K c <= k.

The slack s >= 0 is penalised linearly (the paper's w ||s|| with a scalar s), not
squared: a linear penalty is exact, so s is exactly 0 whenever a quasi-static point
exists (w above the constraint multipliers), and both formulations then return the
same point. A squared penalty always trades a little slack for a shorter move, which
would make "s = 0" meaningless as a feasibility flag. Small quadratic terms on s and
beta keep the Hessian positive definite: the one on s is O(10) on purpose (1e-6 made
daqp cycle on a third of random problems, 1 let proxsuite stop early), the one on beta
is tiny because it biases c (measured: 1e-6 -> 6e-6 m, 1e-8 -> 6e-8 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.centroidal import cutting_planes
from planner.centroidal.equilibrium import support_region, wrench_equality
from planner.centroidal.polytopes import Polytope
from planner.centroidal.settings import (
    CUT_FROM_GENERATORS,
    CUT_FROM_ROWS,
    DEPTH_SHARE,
    FORCE_REG,
    LINEAR_REG,
    SLACK_REG,
    SLACK_TOL,
    W_SLACK,
)
from planner.errors import PlannerOutcome
from planner.solvers import INF, solve_lp, solve_qp

QP13_METHODS = ("auto", "cuts", "direct")
COST_KINDS = ("nearest", "tired", "groovy", "lowest", "right", "target")


class TransitionInfeasible(PlannerOutcome, ValueError):
    """No kinematically feasible point exists (the kinematic polytope is empty), or the
    solver failed; `status` is the solver's."""

    def __init__(self, message: str, status: str):
        super().__init__(message)
        self.status = status


@dataclass(frozen=True, eq=False)
class Cost:
    """Which feasible point to pick (section 7.3).

    nearest  closest to the previous COM (default, section 5.1);
    tired    least travel: shortest detour previous COM -> c -> `goal` (squared
             lengths); without a goal it is `nearest`;
    groovy   largest lateral swing |lat . (c - c_prev)|: maximising a convex function is
             not convex, so both sides are solved as convex problems (push toward the
             far lateral side) and the larger swing is kept;
    lowest   lowest COM;
    right    furthest to the character's right, given its `heading` (world xy);
    target   nearest to a user `target` point (the point a user dragged).
    """

    kind: str = "nearest"
    goal: np.ndarray | None = None
    target: np.ndarray | None = None
    heading: np.ndarray | None = None

    def __post_init__(self):
        if self.kind not in COST_KINDS:
            raise ValueError(f"unknown cost {self.kind!r}; choose one of {COST_KINDS}")
        if self.kind == "target" and self.target is None:
            raise ValueError("cost 'target' needs a target point")
        if self.kind in ("right", "groovy") and self.heading is None:
            raise ValueError(f"cost {self.kind!r} needs the character heading")


NEAREST = Cost()


@dataclass(frozen=True, eq=False)
class Transition:
    point: np.ndarray  # (3,) the transition COM, always kinematically feasible
    slack: float  # 0 when quasi-static feasible, else the violation
    formulation: str  # "qp6" or "qp13"
    cost: str
    backend: str
    forces: np.ndarray | None = None  # beta of QP (13), in units of the weight m|g|
    # m inside the static region of the phase with fewer contacts (Euclidean, per facet); nan: not
    # computed
    depth: float = float("nan")

    @property
    def quasi_static(self) -> bool:
        return self.slack <= SLACK_TOL


def lateral_axis(heading) -> np.ndarray:
    """Unit vector to the character's left, from its heading in the world xy plane."""
    h = np.asarray(heading, float).copy()
    h[2] = 0.0
    h /= np.linalg.norm(h)
    return np.array([-h[1], h[0], 0.0])


def _cost_terms(cost: Cost, c_prev: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Hc, gc) on the 3 COM variables for 1/2 c'Hc c + gc'c; several for groovy."""
    I = np.eye(3)
    if cost.kind == "nearest" or (cost.kind == "tired" and cost.goal is None):
        return [(2.0 * I, -2.0 * c_prev)]
    if cost.kind == "tired":
        return [(4.0 * I, -2.0 * (c_prev + np.asarray(cost.goal, float)))]
    if cost.kind == "target":
        return [(2.0 * I, -2.0 * np.asarray(cost.target, float))]
    reg = (2.0 * LINEAR_REG * I, -2.0 * LINEAR_REG * c_prev)
    if cost.kind == "lowest":
        return [(reg[0], reg[1] + np.array([0.0, 0.0, 1.0]))]
    left = lateral_axis(cost.heading)
    if cost.kind == "right":
        return [(reg[0], reg[1] + left)]
    return [(reg[0], reg[1] + left), (reg[0], reg[1] - left)]  # groovy: both sides


def _solve(terms, extra: int, C, u, E, b, w, backend, c_prev, cost: Cost, lb=None):
    """Solve the QP for each cost term and keep the best (groovy needs two)."""
    n = lb.size if lb is not None else C.shape[1]
    best = None
    for Hc, gc in terms:
        H = np.zeros((n, n))
        H[:3, :3] = Hc
        H[n - 1, n - 1] = 2.0 * SLACK_REG
        if extra:
            # tiny proximal term on the forces keeps the (13) Hessian definite
            idx = np.arange(3, 3 + extra)
            H[idx, idx] = 2.0 * FORCE_REG
        g = np.zeros(n)
        g[:3] = gc
        g[n - 1] = w
        r = solve_qp(H, g, C, u, E, b, lb=lb, backend=backend)
        if not r.ok:
            raise TransitionInfeasible(
                f"transition QP failed ({r.status}): the kinematic polytope is empty or "
                f"the problem is ill posed",
                r.status,
            )
        if best is None or _wider_swing(cost, c_prev, w, r.x, best.x):  # type: ignore[arg-type]  # r.ok
            best = r
    return best


def _wider_swing(cost: Cost, c_prev, w: float, x: np.ndarray, best: np.ndarray) -> bool:
    """Groovy's choice between its two sides ([c, ..., s] solutions): the larger swing, on a
    tie the smaller slack; False for every other cost (one solve only)."""
    if cost.kind != "groovy":
        return False
    left = lateral_axis(cost.heading)
    return bool(abs(left @ (x[:3] - c_prev)) - w * x[-1] > abs(left @ (best[:3] - c_prev)) - w * best[-1])


def qp6(
    A: np.ndarray,
    a: np.ndarray,
    kinematic: Polytope,
    c_prev,
    cost: Cost = NEAREST,
    w: float = W_SLACK,
    backend: str | None = None,
) -> Transition:
    """QP (6): variables [c, s]; A c - s <= a (support region), K c <= k, s >= 0."""
    c_prev = np.asarray(c_prev, float)
    K, k = kinematic.A, kinematic.b
    m, q = A.shape[0], K.shape[0]
    # s >= 0 as a row, not a bound: proxsuite mishandles a box with infinite sides
    C = np.zeros((m + q + 1, 4))
    C[:m, :3] = A
    C[:m, 3] = -1.0
    C[m : m + q, :3] = K
    C[m + q, 3] = -1.0
    u = np.concatenate([a, k, [0.0]])
    r = _solve(_cost_terms(cost, c_prev), 0, C, u, None, None, w, backend, c_prev, cost)
    return Transition(r.x[:3].copy(), max(float(r.x[3]), 0.0), "qp6", cost.kind, r.backend)


def qp13(
    G: np.ndarray,
    D: np.ndarray,
    d: np.ndarray,
    kinematic: Polytope,
    c_prev,
    cost: Cost = NEAREST,
    w: float = W_SLACK,
    margin: float = 0.0,
    backend: str | None = None,
    method: str = "auto",
) -> Transition:
    """QP (13): variables [c, beta, s]; G beta - D c = d, beta + s >= margin, K c <= k.

    `margin` > 0 asks every force generator to carry at least that fraction of the
    weight, which keeps the point strictly inside the static region (used by the
    quasi-static time law, which cannot start moving from the region's boundary).
    `method` "cuts" solves it by cutting planes (planner.centroidal.cutting_planes: the same
    optimum, without the force variables' QP) where it applies, "direct" as one QP in
    [c, beta, s] (also the cuts' fallback, and the only method on proxsuite); "auto" takes
    the cuts from CUT_FROM_GENERATORS force generators or CUT_FROM_ROWS kinematic rows up, where
    they are the faster.
    """
    c_prev = np.asarray(c_prev, float)
    K, k = kinematic.A, kinematic.b
    if method not in QP13_METHODS:
        raise ValueError(f"unknown QP (13) method {method!r}; choose one of {QP13_METHODS}")
    cuts = method == "cuts" or (
        method == "auto" and (G.shape[1] >= CUT_FROM_GENERATORS or K.shape[0] >= CUT_FROM_ROWS)
    )
    if cuts and backend in (None, "daqp"):
        t = _qp13_by_cuts(G, D, d, K, k, c_prev, cost, w, margin)
        if t is not None:
            return t
    nb = G.shape[1]
    n = 3 + nb + 1
    # Solved in gamma = beta + s: beta + s >= margin becomes the simple bound
    # gamma >= margin, which active-set solvers handle without a constraint row
    # (about 2x faster from 4 contacts up); the equality becomes
    # G gamma - (G 1) s - D c = d.
    E = np.hstack([-D, G, -G.sum(axis=1, keepdims=True)])
    lb = np.full(n, -INF)
    lb[3:] = margin
    lb[n - 1] = 0.0
    C = np.zeros((K.shape[0], n))
    C[:, :3] = K
    r = _solve(_cost_terms(cost, c_prev), nb, C, k, E, d, w, backend, c_prev, cost, lb=lb)
    s = float(r.x[n - 1])
    # beta >= margin - s: the equilibrium itself (beta >= 0) is violated only past margin
    slack = max(s - margin, 0.0)
    return Transition(r.x[:3].copy(), slack, "qp13", cost.kind, r.backend, forces=r.x[3 : 3 + nb] - s)


def _qp13_by_cuts(G, D, d, K, k, c_prev, cost: Cost, w: float, margin: float) -> Transition | None:
    best = None
    for Hc, gc in _cost_terms(cost, c_prev):
        sol = cutting_planes.solve(G, D, d, K, k, Hc, gc, w, margin)
        if sol is None:
            return None
        if best is None or _wider_swing(cost, c_prev, w, sol.x, best.x):
            best = sol
    assert best is not None
    s = float(best.x[3])
    return Transition(
        best.x[:3].copy(), max(s - margin, 0.0), "qp13", cost.kind, "daqp-cuts", forces=best.forces
    )


def is_removal(before, after) -> bool:
    """True for a contact removal, False for a creation; phases must differ by one contact."""
    eb, ea = set(before.effectors), set(after.effectors)
    if len(ea) == len(eb) - 1 and ea < eb:
        return True
    if len(ea) == len(eb) + 1 and eb < ea:
        return False
    raise ValueError(f"consecutive phases must differ by exactly one contact: {sorted(eb)} -> {sorted(ea)}")


def region_depth(region, point) -> float:
    """Euclidean depth (m) of `point` inside a support region (< 0: outside)."""
    norms = np.linalg.norm(region.A, axis=1)
    norms[norms == 0.0] = 1.0
    return float(np.min((region.a - region.A @ np.asarray(point, float)) / norms))


def deepest_depth(region, kinematic: Polytope, cap: float = 1.0, backend: str | None = None) -> float:
    """Largest depth (m) a kinematically feasible COM can reach inside the static region;
    -inf when the kinematic polytope is empty, < 0 when the two sets do not meet."""

    norms = np.linalg.norm(region.A, axis=1)
    C = np.vstack(
        [np.hstack([region.A, norms[:, None]]), np.hstack([kinematic.A, np.zeros((kinematic.A.shape[0], 1))])]
    )
    u = np.concatenate([region.a, kinematic.b])
    lb = np.array([-INF, -INF, -INF, -cap])
    ub = np.array([INF, INF, INF, cap])
    r = solve_lp(np.array([0.0, 0.0, 0.0, -1.0]), C=C, u=u, lb=lb, ub=ub, backend=backend)
    return float(r.x[3]) if r.ok else -np.inf  # type: ignore[index]  # r.ok: x is set


def deep_transition(
    region,
    kinematic: Polytope,
    c_prev,
    com_margin: float,
    cost: Cost = NEAREST,
    w: float = W_SLACK,
    backend: str | None = None,
) -> Transition:
    """QP (6) on the support region shrunk by `com_margin` (m, per facet), so that the
    transition point has that much room for the COM to move and accelerate (section 4.1's
    robustness, in metres of COM rather than newtons); when the region within reach is
    shallower, the deepest point's depth is asked instead (with a hair less, so that the
    shrunk set keeps an interior for the QP). `depth` reports what was obtained."""
    norms = np.linalg.norm(region.A, axis=1)
    best = deepest_depth(region, kinematic, backend=backend)
    ask = min(com_margin, DEPTH_SHARE * best) if best > 0.0 else 0.0
    t = qp6(region.A, region.a - ask * norms, kinematic, c_prev, cost, w, backend)
    return Transition(t.point, t.slack, t.formulation, t.cost, t.backend, depth=region_depth(region, t.point))


def transition_point(
    before,
    after,
    c_prev,
    kinematic: Polytope,
    mass: float,
    formulation: str = "qp13",
    cost: Cost = NEAREST,
    region=None,
    w: float = W_SLACK,
    margin: float = 0.0,
    com_margin: float = 0.0,
    backend: str | None = None,
) -> Transition:
    """Transition point between phases `before` and `after` (one contact apart).

    `kinematic` is the kinematic polytope of the phase with more contacts. The
    equilibrium constraints are those of the phase with fewer contacts: its support
    region for QP (6) (computed if `region` is None), its force equality for QP (13).
    `com_margin` > 0 (m) keeps the point that deep inside the support region where the
    region within reach allows it (see deep_transition; QP (6) then, since a depth in
    metres is a shrunk region, not a force bound).
    """
    fewer = after if is_removal(before, after) else before
    if com_margin > 0.0:
        if region is None:
            region = support_region(fewer, mass)
        if not region.empty:
            return deep_transition(region, kinematic, c_prev, com_margin, cost, w, backend)
    if formulation == "qp6":
        if region is None:
            region = support_region(fewer, mass, margin=margin)
        return qp6(region.A, region.a, kinematic, c_prev, cost, w, backend)
    if formulation == "qp13":
        G, D, d = wrench_equality(fewer, mass)
        return qp13(G, D, d, kinematic, c_prev, cost, w, margin, backend)
    raise ValueError(f"unknown formulation {formulation!r} (qp6 or qp13)")


def chain_transitions(
    phases,
    c_start,
    kinematic,
    mass: float,
    formulation: str = "qp13",
    cost=NEAREST,
    regions=None,
    margin: float = 0.0,
    com_margin: float = 0.0,
    backend: str | None = None,
    within=None,
) -> tuple[Transition, ...]:
    """Transition points of a whole sequence, each nearest (per `cost`) to the previous one.

    `kinematic[j]` is the kinematic polytope of phase j; `cost` is one Cost or one per
    transition; `regions[j]` (optional, QP (6) only) the support region of phase j;
    `within[j]` (optional) a polytope transition j must lie in as well.
    """
    out = []
    c_prev = np.asarray(c_start, float)
    for j in range(len(phases) - 1):
        before, after = phases[j], phases[j + 1]
        more = j if is_removal(before, after) else j + 1
        fewer = j + 1 if more == j else j
        cj = cost[j] if isinstance(cost, (list, tuple)) else cost
        region = None if regions is None else regions[fewer]
        reach = kinematic[more] if within is None else kinematic[more].intersect(within[j])
        t = transition_point(
            before,
            after,
            c_prev,
            reach,
            mass,
            formulation,
            cj,
            region,
            margin=margin,
            com_margin=com_margin,
            backend=backend,
        )
        out.append(t)
        c_prev = t.point
    return tuple(out)
