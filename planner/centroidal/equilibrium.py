"""Static and dynamic equilibrium of a contact phase (paper section 4.1, eqs (1), (2), (12)).

Forces are expressed in units of m|g| throughout: the contact forces are f = V beta with
beta >= 0 and the unit friction-cone rays V, and the Newton-Euler equations read

    G beta = w,   w = [(acc - g) / |g| ; c x (acc - g) / |g| + L_dot / (m |g|)]      (eq (1))

which, for acc = 0 and L_dot = 0, is eq (12): G beta = D c + d.  Scaling keeps every
solver on O(1) numbers whatever the character's mass (proxsuite crawls otherwise).

Support region.  With acc = 0 the two horizontal moment rows give the COM linearly:
c_x = -M_y beta, c_y = M_x beta.  What remains is a polytope in beta-space with four
equality rows (three forces, vertical moment) and beta >= 0; the support region is its
image under that 2-D linear map.  We project it exactly with the shadow-vertex
(parametric-objective) simplex: an optimal basis for direction theta stays optimal until
one reduced cost, a sinusoid in theta, crosses zero; pivoting that column in moves to the
next polygon vertex.  One turn of theta visits every vertex once, so the polygon is exact
up to round-off: no inner/outer approximation, hence no area tolerance to choose.
Unbounded regions (e.g. opposing walls allowing internal forces) are clipped to a box of
half-size CLIP_HALF_SIZE around the contacts and marked `clipped`; empty ones come back
as a Region with no vertices whose inequality 0 <= -1 holds nowhere.

Tolerances (planner.centroidal.settings).  The walk's pivots use EQUILIBRIUM_TOL = 1e-9 on
primal values and reduced costs (units of m|g| and metres); walk points closer than
POLYGON_MERGE_TOL = 1e-9 m are merged and vertices whose turning angle has sine below
COLLINEAR_SINE = 1e-9 dropped.  The tests find the polygon's support function equal to an
independent LP's to ~1e-13 m.  `is_static` / `is_dynamically_feasible` accept a margin
down to -EQUILIBRIUM_TOL.

Point checks solve the robustness LP through its 6-variable dual on daqp (exact LP mode);
`twister bench equilibrium` carries the measurements behind these choices.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from planner.centroidal.contacts import Phase
from planner.centroidal.settings import (
    CLIP_HALF_SIZE,
    COLLINEAR_SINE,
    CONTAINS_TOL,
    CROSSING_TOL,
    DANTZIG_PIVOTS,
    EQUILIBRIUM_TOL,
    FLAT_MIN_AREA,
    FLAT_TOL,
    FRICTION_RAYS,
    GRAVITY,
    MARGIN_CAP,
    MARGIN_CAP_TOL,
    PHASE1_TOL,
    POLYGON_MERGE_TOL,
    PRIMAL_MAX_ITER,
    RANGE_TOL,
    RATIO_TIE_TOL,
    REFACTOR_EVERY,
    SIMPLEX_MAX_ITER,
    TURN_TOL,
    VERTEX_TOL,
    WALK_PIVOTS,
    WALK_PIVOTS_PER_COLUMN,
    ZERO_REDUCED_COST,
)
from planner.solvers import shared_lp, solve_lp

_GRAVITY_VECTOR = np.array([0.0, 0.0, -GRAVITY])  # m/s^2, world z up
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, eq=False)
class Region:
    """Quasi-static support region {c : A c <= a}, a vertical prism.

    `vertices` is the polygon (counter-clockwise) for display; empty when no COM can be
    held.  `clipped` says the true region is unbounded and was cut by a large box.
    """

    A: np.ndarray
    a: np.ndarray
    vertices: np.ndarray
    clipped: bool = False

    def contains(self, com, tol: float = CONTAINS_TOL) -> bool:
        return bool(np.all(self.A @ np.asarray(com, float) <= self.a + tol))

    @property
    def empty(self) -> bool:
        return self.vertices.shape[0] == 0


# ---------------------------------------------------------------------------
# wrench generators


@dataclass(frozen=True, eq=False)
class _PhaseData:
    G: np.ndarray  # 6 x 4n: beta -> contact wrench at the origin (unit rays)
    dual_C: np.ndarray  # -G', the dual LP's inequality rows
    dual_u: np.ndarray  # zeros
    dual_E: np.ndarray  # (G 1)' as a 1-row matrix
    eq_rows: np.ndarray  # G rows (f_x, f_y, f_z, tau_z): the projection LP's equalities
    com_rows: np.ndarray  # (-tau_y, tau_x): beta -> COM (x, y) when static


# Keyed by the (immutable) phase so that validating many samples of one phase builds its
# generators once; weak keys so the cache never outlives the phases.
_cache: weakref.WeakKeyDictionary[Phase, _PhaseData] = weakref.WeakKeyDictionary()


def _phase_data(phase: Phase) -> _PhaseData:
    try:
        return _cache[phase]
    except (KeyError, TypeError):
        pass
    V = phase.generators()
    pts = phase.points()
    rays_per_point = V.shape[1] // max(1, len(pts))
    px, py, pz = np.repeat(pts, rays_per_point, axis=0).T
    vx, vy, vz = V
    G = np.empty((6, V.shape[1]))
    G[:3] = V
    G[3] = py * vz - pz * vy
    G[4] = pz * vx - px * vz
    G[5] = px * vy - py * vx
    data = _PhaseData(
        G,
        np.ascontiguousarray(-G.T),
        np.zeros(G.shape[1]),
        G.sum(axis=1)[None, :],
        G[[0, 1, 2, 5]],
        np.vstack([-G[4], G[3]]),
    )
    for arr in (data.G, data.dual_C, data.dual_E, data.eq_rows, data.com_rows):
        arr.setflags(write=False)
    try:
        _cache[phase] = data
    except TypeError:
        pass
    return data


def wrench_generators(phase: Phase) -> np.ndarray:
    """6 x 4n matrix mapping beta to the contact wrench at the origin (unit rays)."""
    return _phase_data(phase).G


def wrench_equality(phase: Phase, mass: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq (12) in units of m|g|: G beta = D c + d, beta >= 0.  Mass cancels."""
    G = np.array(wrench_generators(phase))
    D = np.zeros((6, 3))
    # c x e_z = (c_y, -c_x, 0): the moment of the weight about the origin, negated.
    D[3, 1] = 1.0
    D[4, 0] = -1.0
    d = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    return G, D, d


def gravito_inertial_wrench(com, acc, mass: float, angular_momentum_rate=None) -> np.ndarray:
    """Right-hand side w of eq (1), in units of m|g|."""
    cx, cy, cz = (float(v) for v in com)
    ax, ay, az = (float(v) for v in acc)
    # Scalar arithmetic: np.cross on 3-vectors costs more than the LP's setup.
    fx, fy, fz = ax / GRAVITY, ay / GRAVITY, (az - _GRAVITY_VECTOR[2]) / GRAVITY
    w = np.array([fx, fy, fz, cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx])
    if angular_momentum_rate is not None:
        w[3:] += np.asarray(angular_momentum_rate, float) / (mass * GRAVITY)
    return w


# ---------------------------------------------------------------------------
# point checks: max b0 s.t. G beta = w, beta >= b0, solved through its 6-variable dual
#   min w.y  s.t.  G' y >= 0,  (G 1).y = 1
# (same optimum by LP duality; the dual has 6 unknowns whatever the number of contacts,
# which is what the active-set solver is fast at).


def _margin_of_wrench(data: _PhaseData, w: np.ndarray) -> float:
    if data.G.shape[1] == 0:
        return -math.inf
    r = solve_lp(w, C=data.dual_C, u=data.dual_u, E=data.dual_E, b=_ONE, regularisation=0.0)
    return _margin_from_dual(data, w, r)


def _margin_from_dual(data: _PhaseData, w: np.ndarray, r) -> float:
    if r.ok:
        return float(w @ r.x)
    if not _in_range(data.G, w):
        # No forces at all balance w (e.g. a lone point contact not under the COM): the
        # dual is unbounded and the solver gives up.
        return -math.inf
    if r.status == "infeasible":
        return math.inf  # dual infeasible, primal unbounded: internal forces squeeze
    return _primal_margin(data, w)


def _primal_margin(data: _PhaseData, w: np.ndarray) -> float:
    """max b0 with G beta' + b0 G 1 = w, beta' >= 0, b0 capped: the slow, sure way."""
    G = data.G
    n = G.shape[1]
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    lb = np.r_[np.zeros(n), -MARGIN_CAP]
    ub = np.r_[np.full(n, np.inf), MARGIN_CAP]
    r = solve_lp(
        cost, E=np.hstack([G, data.dual_E.T]), b=w, lb=lb, ub=ub, regularisation=0.0, max_iter=PRIMAL_MAX_ITER
    )
    if not r.ok:
        return -math.inf
    b0 = float(r.x[-1])  # type: ignore[index]  # r.ok: x is set
    return math.inf if b0 >= MARGIN_CAP * (1 - MARGIN_CAP_TOL) else b0


_ONE = np.ones(1)


def _in_range(G: np.ndarray, w: np.ndarray) -> bool:
    x, *_ = np.linalg.lstsq(G, w, rcond=None)
    return bool(np.linalg.norm(G @ x - w) <= RANGE_TOL * (1.0 + np.linalg.norm(w)))


def static_margin(phase: Phase, com, mass: float) -> float:
    """Largest b0 with G beta = D c + d, beta >= b0 (units of m|g|).

    < 0 when the COM cannot be held, -inf when no contact forces at all balance gravity
    there, +inf when opposing contacts can squeeze without bound (e.g. a chimney).
    """
    return dynamic_margin(phase, com, np.zeros(3), mass)


def is_static(phase: Phase, com, mass: float, margin: float = 0.0) -> bool:
    return static_margin(phase, com, mass) >= margin - EQUILIBRIUM_TOL


def dynamic_margin(phase: Phase, com, acc, mass: float, angular_momentum_rate=None) -> float:
    """Robustness of eq (1) for a COM state (L_dot = 0 by default)."""
    return _margin_of_wrench(
        _phase_data(phase), gravito_inertial_wrench(com, acc, mass, angular_momentum_rate)
    )


def is_dynamically_feasible(
    phase: Phase, com, acc, mass: float, margin: float = 0.0, angular_momentum_rate=None
) -> bool:
    return dynamic_margin(phase, com, acc, mass, angular_momentum_rate) >= margin - EQUILIBRIUM_TOL


def dynamic_margins(phase: Phase, coms, accs, mass: float, angular_momentum_rates=None) -> np.ndarray:
    """dynamic_margin for many samples (rows of coms / accs) of one phase, in one batch."""
    coms = np.atleast_2d(np.asarray(coms, float))
    accs = np.broadcast_to(np.asarray(accs, float), coms.shape)
    data = _phase_data(phase)
    f = (accs - _GRAVITY_VECTOR) / GRAVITY
    W = np.hstack([f, np.cross(coms, f)])
    if angular_momentum_rates is not None:
        W[:, 3:] += np.broadcast_to(np.asarray(angular_momentum_rates, float), coms.shape) / (mass * GRAVITY)
    if data.G.shape[1] == 0:
        return np.full(len(W), -math.inf)
    out = np.empty(len(W))
    pending = np.arange(len(W))
    solve = shared_lp(6, C=data.dual_C, u=data.dual_u, E=data.dual_E, b=_ONE)
    # Samples along a curve mostly share the dual's optimal vertex: each LP solved serves
    # every pending sample that vertex is provably optimal for (_optimal_for), so a curve
    # of 129 samples takes a handful of LPs (measured on the croc bench's one-step curves:
    # 44 LPs for 3612 samples, margins equal to 1e-16).
    while pending.size:
        s, rest = pending[0], pending[1:]
        r = solve(W[s])
        out[s] = _margin_from_dual(data, W[s], r)
        if r.ok and rest.size:
            took = _optimal_for(data, r, W[rest])
            out[rest[took]] = W[rest[took]] @ r.x
            rest = rest[~took]
        pending = rest
    return out


def _optimal_for(data: _PhaseData, r, W: np.ndarray) -> np.ndarray:
    """Which wrenches (rows of W) the dual LP's solution r.x is also optimal for, by the KKT
    conditions on r's working set A (the generators with a non-zero multiplier, all with
    G_i . y = 0 at y = r.x): w = sum_A lambda_i G_i + mu (G 1) with every lambda_i >= 0. y
    stays feasible whatever w, so that certificate proves it optimal for w, with margin
    w . y (= mu). The rest need LPs of their own."""
    n = data.G.shape[1]
    assert r.multipliers is not None and r.x is not None  # shared_lp's optimal results carry both
    Ga = data.G[:, np.flatnonzero(r.multipliers[:n] != 0.0)]
    if np.any(np.abs(Ga.T @ r.x) > VERTEX_TOL):
        return np.zeros(len(W), bool)
    M = np.column_stack([Ga, data.dual_E[0]])
    L, *_ = np.linalg.lstsq(M, W.T, rcond=None)
    residual = np.abs(M @ L - W.T).max(axis=0)
    scale = 1.0 + np.abs(W).max(axis=1)
    return np.all(L[:-1] >= -VERTEX_TOL, axis=0) & (residual <= VERTEX_TOL * scale)


# ---------------------------------------------------------------------------
# support region


def _empty_region() -> Region:
    # 0 <= -1: contains nothing, and keeps downstream "A c <= a" code working.
    return Region(np.zeros((1, 3)), -np.ones(1), np.zeros((0, 2)))


def _projection_problem(phase: Phase, margin: float):
    """Standard-form LP data: A x = b, x >= 0, COM_xy = P x + offset, x = beta - margin."""
    data = _phase_data(phase)
    A, P = data.eq_rows, data.com_rows
    b = np.array([0.0, 0.0, 1.0, 0.0])  # unit vertical force, zero vertical moment
    if margin == 0.0:
        return A, b, P, np.zeros(2)
    ones = np.ones(A.shape[1])
    return A, b - margin * (A @ ones), P, margin * (P @ ones)


# The projection LPs have at most 8 rows and ~100 columns.  One dense tableau
#     M = [ B^-1 A         | B^-1 b      ]   (m constraint rows)
#         [ c - c_B B^-1 A | -c_B B^-1 b ]   (one row per objective)
# updated by a rank-one row operation per pivot costs a handful of numpy calls, less than
# the generic solvers' call overhead alone, and it keeps the basis that the shadow-vertex
# walk needs.  The last column of the objective rows holds minus the objective values,
# i.e. minus the projected vertex for the two rows of P.


def _pivot(M, basis, l, j):
    row = M[l] / M[l, j]
    M -= M[:, j : j + 1] * row
    M[l] = row
    basis[l] = j


def _ratio_test(M, m, j):
    """Leaving row of the primal ratio test on column j, or None if the edge is unbounded."""
    best, leave, best_piv = math.inf, None, 0.0
    for i, (ai, xi) in enumerate(M[:m, [j, -1]].tolist()):
        if ai > EQUILIBRIUM_TOL:
            r = max(xi, 0.0) / ai
            # Among ties take the largest pivot: better-conditioned degenerate steps.
            if r < best - RATIO_TIE_TOL or (r <= best + RATIO_TIE_TOL and ai > best_piv):
                best, leave, best_piv = r, i, ai
    return leave


def _maximise(M, m, basis, row, max_iter=SIMPLEX_MAX_ITER):
    """Primal simplex on objective row `row` of the tableau (Dantzig, then Bland's rule)."""
    for it in range(max_iter):
        r = M[row, :-1]
        if it < DANTZIG_PIVOTS:
            j = int(np.argmax(r))
            if r[j] <= EQUILIBRIUM_TOL:
                return "optimal"
        else:  # Bland's rule cannot cycle; only reached on stubborn degeneracy
            cand = np.flatnonzero(r > EQUILIBRIUM_TOL)
            if cand.size == 0:
                return "optimal"
            j = int(cand[0])
        l = _ratio_test(M, m, j)
        if l is None:
            return "unbounded"
        _pivot(M, basis, l, j)
    return "max_iter"


def _initial_basis(A, b, P):
    """Phase 1 with artificial columns, then a basis optimal for direction +x.

    Returns (basis, kept_rows), or None when the LP is infeasible (empty region).
    Rows whose artificial cannot leave the basis are linear combinations of the others
    (their row of B^-1 A vanishes with coefficient 1 on themselves), so they are dropped.
    """
    m, n = A.shape
    sign = np.where(b < 0, -1.0, 1.0)
    M = np.zeros((m + 3, n + m + 1))
    M[:m, :n] = A * sign[:, None]
    M[:m, n : n + m] = np.eye(m)
    M[:m, -1] = b * sign
    # Objective "maximise -sum(artificials)" in reduced form, then the two rows of P.
    M[m, :n] = M[:m, :n].sum(axis=0)
    M[m, -1] = M[:m, -1].sum()
    M[m + 1 :, :n] = P
    basis = list(range(n, n + m))
    if _maximise(M, m, basis, m) != "optimal":
        raise RuntimeError("phase 1 did not converge")
    if M[m, -1] > PHASE1_TOL:
        return None  # the artificials cannot all vanish: infeasible
    keep = []
    for l in range(m):
        if basis[l] >= n:
            row = np.abs(M[l, :n])
            j = int(np.argmax(row))
            if row[j] <= EQUILIBRIUM_TOL:
                continue
            _pivot(M, basis, l, j)
        keep.append(l)
    dropped = [basis[l] - n for l in range(m) if l not in keep]
    M = M[keep + [m + 1, m + 2]][:, list(range(n)) + [n + m]]
    basis = [basis[l] for l in keep]
    status = _maximise(M, len(keep), basis, len(keep))
    if status == "unbounded":
        raise _Unbounded
    if status != "optimal":
        raise RuntimeError(f"support region LP: {status}")
    return basis, [k for k in range(m) if k not in dropped]


def _fresh_tableau(A, b, P, basis):
    m, n = A.shape
    Binv = np.linalg.inv(A[:, basis])
    M = np.empty((m + 2, n + 1))
    M[:m, :n] = Binv @ A
    M[:m, n] = Binv @ b
    PB = P[:, basis]
    M[m:, :n] = P - PB @ M[:m, :n]
    M[m:, basis] = 0.0
    M[m:, n] = -(PB @ M[:m, n])
    return M


def _shadow_vertices(A, b, P, basis):
    """Walk the polygon counter-clockwise from the vertex optimal for direction +x.

    Raises _Unbounded when an unbounded edge is met.
    """
    m, n = A.shape
    basis = list(basis)
    verts = []
    turned = theta = 0.0
    dead_level = (ZERO_REDUCED_COST * (1.0 + np.abs(P).max())) ** 2
    basic = np.zeros(n)  # +inf on basic columns: they never enter
    basic[basis] = np.inf
    for pivots in range(WALK_PIVOTS_PER_COLUMN * n + WALK_PIVOTS):
        if pivots % REFACTOR_EVERY == 0:
            # Refactor from scratch now and then, so rank-one updates cannot drift.
            M = _fresh_tableau(A, b, P, basis)
        verts.append(-M[m:, n])
        c, s = math.cos(theta), math.sin(theta)
        # Row 0: minus the reduced cost at theta (>= 0 while optimal); row 1: its
        # derivative in theta.  atan2 of the two is the angle to the upward zero crossing.
        VD = np.array([[-c, -s], [-s, c]]) @ M[m:, :n]
        delta = np.arctan2(VD[0], VD[1]) % _TWO_PI
        delta[delta > _TWO_PI - CROSSING_TOL] = 0.0  # already (numerically) crossing
        delta += basic
        while True:
            j = int(np.argmin(delta))
            step = delta[j]
            r0, r1 = M[m, j], M[m + 1, j]
            if step == math.inf or r0 * r0 + r1 * r1 > dead_level:
                break
            delta[j] = math.inf  # zero reduced cost: entering changes nothing
        if step == math.inf:
            break  # a single point
        turned += step
        if turned >= _TWO_PI - TURN_TOL:
            break
        theta += step
        l = _ratio_test(M, m, j)
        if l is None:
            raise _Unbounded
        basic[basis[l]] = 0.0
        basic[j] = math.inf
        _pivot(M, basis, l, j)
    else:
        raise RuntimeError("support region projection did not close the polygon")
    return np.array(verts)


def _boxed(A, b, P, offset, centre, half):
    """Add rows lo <= P x + offset <= hi with slack columns, to bound the projection."""
    m, n = A.shape
    A2 = np.zeros((m + 4, n + 4))
    A2[:m, :n] = A
    A2[m : m + 2, :n] = P
    A2[m + 2 :, :n] = -P
    A2[m:, n:] = np.eye(4)
    hi = centre + half - offset
    lo = centre - half - offset
    b2 = np.concatenate([b, hi, -lo])
    P2 = np.hstack([P, np.zeros((2, 4))])
    return A2, b2, P2


def _project(A, b, P):
    """Vertices of {P x : A x = b, x >= 0} in walk order, or None if empty."""
    start = _initial_basis(A, b, P)
    if start is None:
        return None
    basis, rows = start
    if len(rows) < A.shape[0]:
        A, b = A[rows], b[rows]
    return _shadow_vertices(A, b, P, basis)


class _Unbounded(Exception):
    pass


def clean_polygon(points: np.ndarray, tol: float = POLYGON_MERGE_TOL) -> np.ndarray:
    """Drop repeated and collinear vertices of a closed counter-clockwise walk."""
    v = np.asarray(points, float)
    while len(v) > 1:
        step = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)
        keep = step > tol
        if keep.all():
            break
        if not keep.any():
            return v[:1]
        v = v[keep]
    while len(v) > 2:
        e_in = v - np.roll(v, 1, axis=0)
        e_out = np.roll(v, -1, axis=0) - v
        cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
        scale = np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1)
        keep = cross > COLLINEAR_SINE * scale
        if keep.all():
            break
        if keep.sum() < 2:
            # Everything on one line: keep the two extreme points.
            d = v - v[0]
            t = d @ (d[np.argmax(np.linalg.norm(d, axis=1))])
            return v[[np.argmin(t), np.argmax(t)]]
        v = v[keep]
    return v


def halfplanes(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows (A, a) of a convex polygon (CCW vertices), a segment or a point, with A[:, 2] = 0."""
    k = len(vertices)
    if k == 1:
        p = vertices[0]
        A2 = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        a = A2 @ p
    elif k == 2:
        t = vertices[1] - vertices[0]
        t /= np.linalg.norm(t)
        nrm = np.array([t[1], -t[0]])
        A2 = np.array([nrm, -nrm, t, -t])
        a = np.array([nrm @ vertices[0], -nrm @ vertices[0], t @ vertices[1], -t @ vertices[0]])
    else:
        edges = np.roll(vertices, -1, axis=0) - vertices
        A2 = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        A2 /= np.linalg.norm(A2, axis=1)[:, None]
        a = np.einsum("ij,ij->i", A2, vertices)
    A = np.hstack([A2, np.zeros((len(A2), 1))])
    return A, a


def support_region(phase: Phase, mass: float, margin: float = 0.0) -> Region:
    """COM positions with static_margin >= margin, as A c <= a and polygon vertices."""
    if len(phase) == 0:
        return _empty_region()
    if margin == 0.0:
        flat = _polygon_region(phase)
        if flat is not None:
            return flat
    A, b, P, offset = _projection_problem(phase, margin)
    clipped = False
    try:
        verts = _project(A, b, P)
    except _Unbounded:
        centre = phase.points()[:, :2].mean(axis=0)
        A, b, P = _boxed(A, b, P, offset, centre, CLIP_HALF_SIZE)
        verts = _project(A, b, P)
        clipped = True
    if verts is None:
        return _empty_region()
    verts = clean_polygon(verts + offset)
    Ah, ah = halfplanes(verts)
    return Region(Ah, ah, verts, clipped)


# ---------------------------------------------------------------------------
# the region in closed form: one contact, or contacts flat on one horizontal plane


def _polygon_region(phase: Phase) -> Region | None:
    """The support region without the projection, where it is the vertical projection of
    the contact polygon (the convex hull of the contact points), or None.

    Gravity is a vertical force on the line through the COM; contact forces with that
    resultant and no moment about the point p where the line meets the contact plane have
    their centre of pressure (of the normal forces, inside the polygon) at p and no torsion.
    For one contact every point has the same friction pyramid: the forces (nu_i / N) F do it
    when the pyramid holds F, and nothing does otherwise. For contacts on one horizontal plane
    F is normal to it: no friction is needed. Either way the COM's xy lies over the polygon.
    Elsewhere (tilted contacts, several planes) friction shapes the region: None, and the
    projection decides. Ties (gravity on the pyramid's boundary, a polygon of no area) are
    the projection's too."""
    contacts = phase.contacts
    if len(contacts) == 1:
        inside = _gravity_in_pyramid(contacts[0])
        if inside is None:
            return None
        if not inside:
            return _empty_region()
    elif not _flat_horizontal(contacts):
        return None
    hull = _convex_hull_2d(phase.points()[:, :2].tolist())
    if len(hull) < 3 or _area(hull) < FLAT_MIN_AREA:
        return None
    verts = np.array(hull)
    A, a = halfplanes(verts)
    return Region(A, a, verts, False)


# (cos, sin) of friction_generators' ray angles about the contact normal
_RAY_DIRECTIONS = [
    (math.cos(_TWO_PI * k / FRICTION_RAYS), math.sin(_TWO_PI * k / FRICTION_RAYS))
    for k in range(FRICTION_RAYS)
]


def _gravity_in_pyramid(contact) -> bool | None:
    """Whether the contact's friction pyramid (friction_generators': rays at angles 2 pi k /
    FRICTION_RAYS about the normal) holds a vertical force: True inside, False outside, None
    within FLAT_TOL of a facet. Facet k's inward normal is g_k x g_k+1; in plain floats, as
    the rays change with every contact's friction."""
    mu = contact.friction
    vx, vy, vz = contact.rotation[2].tolist()  # the world's z in the contact frame
    sides = []
    for (c0, s0), (c1, s1) in zip(_RAY_DIRECTIONS, _RAY_DIRECTIONS[1:] + _RAY_DIRECTIONS[:1]):
        x0, y0, x1, y1 = mu * c0, mu * s0, mu * c1, mu * s1
        nx, ny, nz = y0 - y1, x1 - x0, x0 * y1 - y0 * x1
        sides.append((nx * vx + ny * vy + nz * vz) / math.sqrt(nx * nx + ny * ny + nz * nz))
    if min(sides) > FLAT_TOL:
        return True
    if min(sides) < -FLAT_TOL:
        return False
    return None


def _flat_horizontal(contacts) -> bool:
    """Every contact normal vertical and every point at one height (within FLAT_TOL)."""
    heights = []
    for c in contacts:
        n = c.rotation[:, 2]
        if abs(n[0]) > FLAT_TOL or abs(n[1]) > FLAT_TOL or n[2] <= 0.0:
            return False
        heights.extend(c.points[:, 2].tolist())
    return max(heights) - min(heights) <= FLAT_TOL


def _convex_hull_2d(points: list) -> list:
    """Counter-clockwise hull vertices of a handful of points (Andrew's monotone chain);
    collinear and repeated points dropped."""
    pts = sorted(set(map(tuple, points)))
    if len(pts) < 3:
        return pts

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= POLYGON_MERGE_TOL**2:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return lower[:-1] + upper[:-1]


def _turn(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _area(v: list) -> float:
    return 0.5 * sum(v[i - 1][0] * v[i][1] - v[i][0] * v[i - 1][1] for i in range(len(v)))
