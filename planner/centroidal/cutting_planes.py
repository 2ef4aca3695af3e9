"""QP (13) by cutting planes: the support region's facets found as the optimum needs them.

QP (13) asks for forces beta >= margin - s with G beta = D c + d. For a given COM c that
holds for some beta exactly when the robustness LP of the point checks,

    b0(c) = max { b : G beta = D c + d, beta >= b } = min { (D c + d).y : G'y >= 0, (G 1).y = 1 },

is at least margin - s. b0 is the least of finitely many linear functions of c (one per vertex
y of the dual's feasible set, the support region's facets), so QP (13) is the small QP in
(c, s) of the cost, K c <= k, s >= 0 and every cut (D c + d).y >= margin - s. Kelley's method
builds only the cuts the optimum needs: solve the small QP with the cuts found so far, read
the dual LP's optimum y at its point, and stop once b0 holds there (that point is then
optimal for the whole problem, which the cuts only relax); otherwise add y's cut, which the
point violates, and solve again. Each round is a 4-variable QP and a 6-variable LP, where the
direct formulation has 3 + 4n + 1 variables whose force bounds are nearly all active at the
optimum (an active-set solver adds them one by one: 90 rounds for six surface contacts).

The LP's multipliers are forces that balance the wrench, which the Transition reports. Phases
whose generators do not span the six wrench directions (two point feet), or an LP that is not
solved to optimality, or a round cap, leave the problem to the direct formulation: `solve`
returns None.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.centroidal.settings import CUT_ROUNDS, CUT_TOL, SLACK_REG
from planner.solvers import INF, solve_stacked

# a dual optimum this large is a ray of an unbounded LP capped by the solver's "infinite" bounds
# (generators that do not span the wrenches: no forces balance that COM)
_RAY = 1e6


@dataclass(frozen=True)
class CutSolution:
    x: np.ndarray  # (4,) c and s
    forces: np.ndarray  # beta: G beta = D c + d, beta >= margin - s
    rounds: int


def _dual_layout(nb: int):
    """(upper, lower, sense) of the dual LP over y (6 free variables, nb rows G'y >= 0 and
    the equality (G 1).y = 1); daqp takes writable arrays only."""
    upper = np.full(7 + nb, INF)
    upper[-1] = 1.0
    lower = np.zeros(7 + nb)
    lower[:6] = -INF
    lower[-1] = 1.0
    sense = np.zeros(7 + nb, np.int32)
    sense[-1] = 5
    return upper, lower, sense


class _Rounds:
    """The small QP's arrays, cut rows appended in place."""

    def __init__(self, K: np.ndarray, k: np.ndarray, Hc: np.ndarray, gc: np.ndarray, w: float):
        q = K.shape[0]
        self.q = q
        self.H = np.zeros((4, 4))
        self.H[:3, :3] = Hc
        self.H[3, 3] = 2.0 * SLACK_REG
        self.g = np.empty(4)
        self.g[:3] = gc
        self.g[3] = w
        self.A = np.zeros((q + CUT_ROUNDS, 4))
        self.A[:q, :3] = K
        self.upper = np.full(4 + q + CUT_ROUNDS, INF)
        self.upper[4 : 4 + q] = k
        self.lower = np.full(4 + q + CUT_ROUNDS, -INF)
        self.lower[3] = 0.0  # s >= 0
        self.sense = np.zeros(4 + q + CUT_ROUNDS, np.int32)
        self.cuts = 0

    def solve(self):
        m = self.q + self.cuts
        return solve_stacked(
            self.H, self.g, self.A[:m], self.upper[: 4 + m], self.lower[: 4 + m], self.sense[: 4 + m]
        )

    def add(self, y: np.ndarray, D: np.ndarray, d: np.ndarray, margin: float) -> None:
        """The cut (D c + d).y >= margin - s."""
        row = self.q + self.cuts
        self.A[row, :3] = -(y @ D)
        self.A[row, 3] = -1.0
        self.upper[4 + row] = float(d @ y) - margin
        self.cuts += 1


def solve(G, D, d, K, k, Hc, gc, w: float, margin: float) -> CutSolution | None:
    """QP (13)'s optimum for the cost 1/2 c'Hc c + gc'c + w s (+ its slack term), or None when
    the direct formulation must solve it (see the module docstring)."""
    nb = G.shape[1]
    A_dual = np.empty((nb + 1, 6))
    A_dual[:nb] = G.T
    A_dual[nb] = G.sum(axis=1)
    upper, lower, sense = _dual_layout(nb)
    H_dual = np.zeros((6, 6))
    rounds = None
    x = _unconstrained(K, k, Hc, gc)
    for r in range(1, CUT_ROUNDS + 1):
        if x is None:
            if rounds is None:
                rounds = _Rounds(K, k, Hc, gc, w)
            qp = rounds.solve()
            if not qp.ok:
                return None
            x = qp.x
            assert x is not None
        wrench = D @ x[:3] + d
        lp = solve_stacked(H_dual, wrench, A_dual, upper, lower, sense, lp=True)
        if lp.x is None or lp.multipliers is None or np.abs(lp.x).max() > _RAY:
            return None
        b0 = float(wrench @ lp.x)
        if b0 >= margin - x[3] - CUT_TOL:
            # stationarity of the dual: wrench = G lam + b0 G 1, lam >= 0 (daqp's multipliers
            # of lower bounds are <= 0)
            forces = np.maximum(-lp.multipliers[6 : 6 + nb], 0.0) + b0
            return CutSolution(x, forces, r)
        if r == CUT_ROUNDS:
            break
        if rounds is None:
            rounds = _Rounds(K, k, Hc, gc, w)
        rounds.add(lp.x, D, d, margin)
        x = None
    return None


def _unconstrained(K, k, Hc, gc) -> np.ndarray | None:
    """[c, s] of the cost's own minimum (s = 0) when c is kinematically feasible: the first
    round's QP would return it."""
    h = np.diagonal(Hc)
    # every cost of planner.centroidal.transition is a multiple of the identity on c: a
    # division, where a 3 x 3 solve's call costs a sixth of the whole QP
    diagonal = h.min() > 0.0 and np.count_nonzero(Hc) == h.size
    c = -gc / h if diagonal else np.linalg.solve(Hc, -gc)
    if (K @ c <= k).all():
        return np.array([c[0], c[1], c[2], 0.0])
    return None
