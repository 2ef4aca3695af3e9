"""COM trajectories over a contact sequence (paper sections 5.2 and 6).

Two modes, one output (`ComCurve`: timed Bezier pieces plus the phase schedule):

- quasi-static: the polyline through the transition points, each segment a rest-to-rest
  quintic, so the COM stops at every transition (section 5.2);
- 2PAC: one Bezier curve per window of two or three phases with the transition points as
  attractors (equations (8), (9)), windows joined without stopping (section 6.4.1).

Kinematic feasibility is by construction (convex hull property of Bezier curves): every
control point of a window's curve lies in the kinematic polytope of the window's phase
with fewest contacts, and a contact is kept only while the control points of the
sub-curve it spans lie in the polytope of the phase that contains it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.centroidal.bezier import (
    Bezier,
    State,
    attractor_curve,
    boundary_points,
    prefix_points,
    segment,
    suffix_points,
)
from planner.centroidal.equilibrium import dynamic_margins
from planner.centroidal.settings import (
    BASE_SPEED,
    BASE_TURN_SPEED,
    COM_SPEED,
    EFFECTOR_SPEED,
    GRID,
    JOINT_SPEED_SHARE,
    JUNCTION,
    KIN_PRECONDITION_TOL,
    KIN_TOL,
    MARGIN_TOL,
    MAX_SLOWDOWN,
    MIN_DURATION,
    MIN_SWING,
    QS_FORCE_MARGIN,
    QS_MAX_STRETCHES,
    QS_STRETCH,
    REST_TOL,
    SLOW_TOL,
    STRICT_SLOW_TOL,
    SWING_TOL,
    SWITCH_TIME,
    TIE_CENTRE,
    TIE_LENGTH,
    VALIDATION_RATE,
)
from planner.centroidal.transition import NEAREST, Transition, chain_transitions, is_removal
from planner.errors import PlannerOutcome


@dataclass(frozen=True)
class Timing:
    """Duration of a move from a weighted distance between start and goal (section 6.4.2).

    The paper scales time by a weighted distance between the start and goal whole-body
    configurations. Two distances enter here, and the move takes the longer time:
    the COM displacement and the displacement of the moving effector, each divided by a
    nominal speed, plus a fixed time per contact switch; and `configuration_time`, the time
    the joints need to go from the start to the goal configuration at their velocity limits
    (see `configuration_time()`; 0 when the caller has no goal configuration). `speed` is
    the user's factor (2 = twice as fast) and scales both.

    `configuration_time` is the time of the whole move: it bounds each window's duration,
    which is the move's duration for the one-window moves of the game (a removal then a
    creation, or one switch alone).
    """

    speed: float = 1.0
    com_speed: float = COM_SPEED  # m/s
    effector_speed: float = EFFECTOR_SPEED  # m/s
    switch_time: float = SWITCH_TIME  # s per contact break or creation
    min_swing: float = MIN_SWING  # s an effector spends in the air within one curve
    min_duration: float = MIN_DURATION  # s
    configuration_time: float = 0.0  # s the joints need for the move (at speed 1)

    def duration(self, com_distance: float, effector_distance: float, switches: int) -> float:
        t = (
            com_distance / self.com_speed
            + effector_distance / self.effector_speed
            + switches * self.switch_time
        )
        return max(t, self.min_duration, self.configuration_time) / self.speed


def configuration_time(
    model,
    q_start,
    q_goal,
    joint_share: float = JOINT_SPEED_SHARE,
    base_speed: float = BASE_SPEED,
    base_turn_speed: float = BASE_TURN_SPEED,
) -> float:
    """Time (s) for a Pinocchio `model` to go from `q_start` to `q_goal` (section 6.4.2's
    whole-body distance, weighted by the inverse joint speeds).

    max over the one-dof joints with a finite velocity limit of |dq_j| / (joint_share *
    v_max_j), and for a free-flyer root its translation / base_speed and its rotation
    angle / base_turn_speed. Joints the goal leaves where they are cost nothing.
    """

    if not 0.0 < joint_share <= 1.0:
        raise ValueError(f"joint_share: must be in (0, 1], got {joint_share!r}")
    q0 = np.asarray(q_start, float).ravel()
    q1 = np.asarray(q_goal, float).ravel()
    if q0.shape != (model.nq,) or q1.shape != (model.nq,):
        raise ValueError(f"q_start, q_goal: expected {model.nq} values each")
    dq = pin.difference(model, q0, q1)
    t = 0.0
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.shortname() == "JointModelFreeFlyer":
            R0 = pin.Quaternion(q0[jm.idx_q + 3 : jm.idx_q + 7]).normalized().toRotationMatrix()
            R1 = pin.Quaternion(q1[jm.idx_q + 3 : jm.idx_q + 7]).normalized().toRotationMatrix()
            move = float(np.linalg.norm(q1[jm.idx_q : jm.idx_q + 3] - q0[jm.idx_q : jm.idx_q + 3]))
            turn = float(np.linalg.norm(pin.log3(R0.T @ R1)))
            t = max(t, move / base_speed, turn / base_turn_speed)
        elif jm.nv == 1:
            vmax = float(model.velocityLimit[jm.idx_v])
            if np.isfinite(vmax) and vmax > 0.0:
                t = max(t, abs(float(dq[jm.idx_v])) / (joint_share * vmax))
    return t


@dataclass(frozen=True, eq=False)
class ComCurve:
    pieces: tuple[Bezier, ...]
    phases: tuple  # the contact phases, in order
    switch_times: np.ndarray  # switch_times[j]: time phase j ends and phase j + 1 starts
    transitions: tuple[Transition, ...]
    mode: str  # "quasi_static" or "2pac"

    @functools.cached_property
    def starts(self) -> np.ndarray:
        out = np.concatenate([[0.0], np.cumsum([p.duration for p in self.pieces])])
        out.setflags(write=False)
        return out

    @functools.cached_property
    def duration(self) -> float:
        return float(sum(p.duration for p in self.pieces))

    @property
    def slacks(self) -> np.ndarray:
        return np.array([t.slack for t in self.transitions])

    @property
    def transition_points(self) -> np.ndarray:
        return np.array([t.point for t in self.transitions]).reshape(-1, 3)

    def _eval(self, t, order: int) -> np.ndarray:
        scalar = np.ndim(t) == 0
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        starts = self.starts
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.pieces) - 1)
        if t.size == 1:  # a frame's reference, the per-frame IK's case: no gathering
            i = int(idx[0])
            piece = self.pieces[i] if order == 0 else self.pieces[i].derivative(order)
            one = piece(t - starts[i])
            return one[0] if scalar else one
        out = np.empty((t.size, 3))
        for i in np.unique(idx):
            mask = idx == i
            piece = self.pieces[i] if order == 0 else self.pieces[i].derivative(order)
            out[mask] = piece(t[mask] - starts[i])
        return out[0] if scalar else out

    def position(self, t):
        return self._eval(t, 0)

    def velocity(self, t):
        return self._eval(t, 1)

    def acceleration(self, t):
        return self._eval(t, 2)

    def phase_index(self, t) -> np.ndarray:
        """Index of the active phase at times t (a switch instant belongs to the next phase)."""
        return np.searchsorted(self.switch_times, np.atleast_1d(np.asarray(t, float)), side="right")

    def sample_times(self, rate: float) -> np.ndarray:
        return np.linspace(0.0, self.duration, max(2, int(np.ceil(rate * self.duration)) + 1))


def inside(polytope, points, tol: float = KIN_TOL) -> np.ndarray:
    """Membership of each of the points (..., 3) in the polytope."""
    pts = np.asarray(points, float)
    viol = pts @ polytope.A.T - polytope.b
    return np.all(viol <= tol, axis=-1)


def windows(phases) -> list[tuple[int, int]]:
    """(first, last) phase indices of the 2PAC windows: three phases for a removal
    followed by a creation (two attractors), two phases otherwise (one attractor)."""
    out, j, n = [], 0, len(phases)
    while j < n - 1:
        if (
            j + 2 < n
            and is_removal(phases[j], phases[j + 1])
            and not is_removal(phases[j + 1], phases[j + 2])
        ):
            out.append((j, j + 2))
            j += 2
        else:
            out.append((j, j + 1))
            j += 1
    return out


def _kinematic_list(phases, kinematic):
    return [kinematic(p) for p in phases] if callable(kinematic) else list(kinematic)


def _swing_distances(phases) -> np.ndarray:
    """dist[j]: how far the effector created between phases j and j+1 travelled since it
    was last in contact (0 for removals and for effectors never seen before)."""
    last = {c.effector: c.translation for c in phases[0].contacts}
    out = np.zeros(max(len(phases) - 1, 0))
    for j in range(len(phases) - 1):
        new = set(phases[j + 1].effectors) - set(phases[j].effectors)
        for e in new:
            c = phases[j + 1].contact(e)
            if e in last:
                out[j] = float(np.linalg.norm(c.translation - last[e]))
            last[e] = c.translation
    return out


# ---------------------------------------------------------------------------
# quasi-static polyline


def quasi_static(
    phases,
    c_start,
    transitions,
    goal=None,
    timing: Timing = Timing(),
    margins=None,
    rate: float = VALIDATION_RATE,
    max_stretch: int = QS_MAX_STRETCHES,
    min_durations=None,
) -> ComCurve:
    """Polyline c_start -> transition points -> goal, stopping at each transition.

    Segment j lies in phase j (both its ends satisfy phase j's constraints, section 5.2).
    With `margins(phase, coms, accs) -> array` the duration of each segment is stretched
    (by QS_STRETCH) until eq (1) holds at every sample (`rate` per second): the quasi-static
    argument only says some slow enough time law exists, so it is searched, not assumed.
    For this to terminate the transition points need a positive margin (QP (13) with
    `margin` > 0): a COM at rest on the boundary of the static region cannot start moving
    inward with any finite acceleration. `min_durations[j]` (s, optional) is a floor on
    segment j's duration, e.g. the time a swinging effector needs in the air.
    """
    pts = [np.asarray(c_start, float)] + [t.point for t in transitions]
    if goal is not None:
        pts.append(np.asarray(goal, float))
    pieces, ends, t0 = [], [], 0.0
    for j in range(len(pts) - 1):
        a, b = pts[j], pts[j + 1]
        T = timing.duration(float(np.linalg.norm(b - a)), 0.0, 1)
        if min_durations is not None:
            T = max(T, float(min_durations[j]))
        piece = segment(a, b, T)
        if margins is not None:
            for _ in range(max_stretch):
                ts = np.linspace(0.0, piece.duration, max(2, int(np.ceil(rate * piece.duration)) + 1))
                coms = piece(ts)
                m = margins(phases[j], coms, piece.acceleration(ts))
                if np.all(m >= -MARGIN_TOL):
                    break
                if _statically_out(margins, phases[j], coms[m < -MARGIN_TOL]):
                    # slower laws tend to the static margins there: none can hold it
                    break
                piece = segment(a, b, QS_STRETCH * piece.duration)
        pieces.append(piece)
        t0 += piece.duration
        ends.append(t0)
    switch = np.array(ends[: len(phases) - 1])
    return ComCurve(tuple(pieces), tuple(phases), switch, tuple(transitions), "quasi_static")


def _statically_out(margins, phase, coms) -> bool:
    """Whether some of these COM positions are out of the phase's static region (eq (1) at
    rest violated): a quasi-static segment through them fails at every pace (measured:
    ANYmal swings stretched ten times over to 22,620 samples, 3-4 s a draw, for nothing)."""
    coms = np.atleast_2d(coms)
    return bool(np.any(margins(phase, coms, np.zeros_like(coms)) < -MARGIN_TOL))


# ---------------------------------------------------------------------------
# 2PAC


@dataclass(frozen=True, eq=False)
class _Window:
    first: int
    last: int
    attractors: np.ndarray
    goal: np.ndarray
    swing: float  # effector travel within the window

    @property
    def degree(self) -> int:
        return 5 + self.attractors.shape[0]

    def duration(self, start, timing: Timing) -> float:
        return timing.duration(float(np.linalg.norm(self.goal - start)), self.swing, self.last - self.first)


def _make_windows(phases, transitions, goals, K) -> list[_Window]:
    swing = _swing_distances(phases)
    out = []
    for f, l in windows(phases):
        goal = None if goals is None else goals[l]
        goal = transitions[l - 1].point if goal is None else np.asarray(goal, float)
        if not inside(K[l], goal, KIN_PRECONDITION_TOL):
            raise ValueError(f"goal COM of phase {l} is outside its kinematic polytope")
        out.append(
            _Window(f, l, np.array([t.point for t in transitions[f:l]]), goal, float(swing[f:l].sum()))
        )
    return out


def _hull_index(phases, w: _Window) -> int:
    """The phase of the window with fewest contacts: its polytope holds every control point."""
    return min(range(w.first, w.last + 1), key=lambda j: len(phases[j]))


def _sub_curves_inside(K, P, u, sub_points) -> np.ndarray:
    """For each u, whether the control points of the sub-curve lie in K.

    Sub-curve control points are convex combinations of P, so a face that holds all of
    P holds them too: only the faces some control point violates need checking (a few
    of the hundreds of a kinematic polytope).
    """
    rows = np.any(P @ K.A.T - K.b > KIN_TOL, axis=0)
    if not rows.any():
        return np.ones(u.size, bool)
    A, b = K.A[rows], K.b[rows]
    return np.all(sub_points(P, u) @ A.T - b <= KIN_TOL, axis=(1, 2))


class OutsidePolytope(PlannerOutcome):
    """A window's attractor curve has a control point outside its kinematic polytope: the
    2PAC trajectory is infeasible (the caller reports it or tries other transition points).
    Not a ValueError, so that a caller catching ValueError alone lets it through, as before."""


class SwingInvalid(PlannerOutcome, ValueError):
    """No swing interval of a window's curve keeps the COM in the swing phase's dynamic
    equilibrium (eq (1)): the caller repairs the curve (e.g. a quasi-static detour)."""


def _candidates(curve: Bezier, phases, w: _Window, K, u):
    """(break, creation) candidate parameters of a window's curve on the grid u.

    Break candidates: u whose sub-curve [0, u] has its control points in K(first) (the
    contact is kept that long); creation candidates: u whose [u, 1] is in K(last). Both
    sets are exact guarantees, not samples.
    """
    P = curve.points
    brk = cre = None
    # u = 0 (break at once) and u = 1 (create at the end) hold by the preconditions
    # checked with a looser tolerance (start in K(first), goal in K(last))
    if is_removal(phases[w.first], phases[w.first + 1]):
        ok = _sub_curves_inside(K[w.first], P, u, prefix_points)
        ok[0] = True
        brk = u[ok]
    if not is_removal(phases[w.last - 1], phases[w.last]):
        ok = _sub_curves_inside(K[w.last], P, u, suffix_points)
        ok[-1] = True
        cre = u[ok]
    return brk, cre


def _switches(
    curve: Bezier, phases, w: _Window, K, timing: Timing, margins, strict: bool = False
) -> tuple[list[float], float]:
    """Normalised switch parameters of a window's curve, and the factor by which the
    window must slow down for its swing to fit (1 when it fits as it is).

    More contacts never shrink the feasible set of eq (1), so a contact is best kept as
    long as kinematics allow: break late, create early. When an effector must also spend
    `min_swing` in the air, the swing is placed where the curve satisfies eq (1) for the
    swing phase at every grid sample; when the longest such interval is too short, the
    window is slowed (a rest-to-rest curve keeps its shape) by the returned factor.
    With `strict`, raises SwingInvalid when no sample span between a break and a
    creation candidate is dynamically valid; otherwise the span with the fewest invalid
    samples is kept, as in the paper.
    """
    u = np.linspace(0.0, 1.0, GRID)
    brk, cre = _candidates(curve, phases, w, K, u)
    if w.last - w.first == 1:
        return ([float(brk.max())] if brk is not None else [float(cre.min())]), 1.0
    # in the user's time scale, so that `speed` rescales the motion and nothing else
    delta = min(timing.min_swing / timing.speed / curve.duration, 0.5)
    B, C = np.meshgrid(brk, cre, indexing="ij")
    # ties: the shortest swing, centred on the attractors (u = 3/7 and 4/7)
    tie = TIE_LENGTH * (C - B) + TIE_CENTRE * np.abs(0.5 * (B + C) - 0.5)
    long_enough = C - B >= delta - SWING_TOL

    def best(score, slow=1.0):
        i, k = np.unravel_index(np.argmin(score), B.shape)
        return [float(B[i, k]), float(C[i, k])], slow

    if margins is None:
        return best(np.where(long_enough, tie, np.inf))
    ts = u * curve.duration
    bad = margins(phases[w.first + 1], curve(ts), curve.acceleration(ts)) < -MARGIN_TOL
    csum = np.concatenate([[0.0], np.cumsum(bad)])
    # the candidates' grid indices, found once per axis of the (break, creation) table
    invalid = csum[np.searchsorted(u, cre)[None, :] + 1] - csum[np.searchsorted(u, brk)[:, None]]
    valid = (invalid == 0) & (C > B)
    # the paper's choice, the fewest invalid samples (2PAC accepts some invalid frames)
    fewest_invalid = np.where(long_enough, invalid + tie, np.inf)
    if not valid.any() and not strict:
        return best(fewest_invalid)
    if not valid.any():
        raise SwingInvalid(
            "the COM leaves the swing phase's support wherever the effector could be in the air"
        )
    if (valid & long_enough).any():
        return best(np.where(valid & long_enough, tie, np.inf))
    # the longest valid swing, slowed down to last delta
    length = np.where(valid, C - B, -np.inf)
    slow = float(delta / length.max())
    if slow > MAX_SLOWDOWN and not strict:
        return best(fewest_invalid)  # too short to slow down for
    return best(-length, slow)


def _junction(
    curve: Bezier, after: float, nxt: _Window, K_next, timing: Timing, preferred: float
) -> tuple[float, State, float]:
    """Where to leave `curve` for the next window (section 6.4.1).

    Returns (u, state, next duration). The next curve starts with the state of
    `curve` at u (C2 junction); u is accepted when that curve's first three control
    points lie in the kinematic polytope of its first phase, which keeps the
    convex-hull guarantee of the next window. u = 1 (stop at the goal) always passes.
    """
    u0 = max(preferred, after + 1.0 / (GRID - 1))
    for u in np.linspace(u0, 1.0, 6)[:-1] if u0 < 1.0 else []:
        st = curve.state(u * curve.duration)
        if np.linalg.norm(st.velocity) < REST_TOL:
            continue
        T = nxt.duration(st.position, timing)
        head, _ = boundary_points(nxt.degree, T, st, State.at_rest(nxt.goal))
        if inside(K_next, head).all():
            return float(u), st, T
    st = State.at_rest(curve.points[-1])
    return 1.0, st, nxt.duration(st.position, timing)


def two_pac(
    phases,
    c_start,
    kinematic,
    transitions,
    goals=None,
    timing: Timing = Timing(),
    margins=None,
    junction: float = JUNCTION,
    strict: bool = False,
) -> ComCurve:
    """2PAC trajectory over a sequence of any length (sections 6.2 and 6.4).

    `kinematic` is a list (one Polytope per phase) or a callable phase -> Polytope;
    `transitions[j]` is between phases j and j + 1; `goals[j]` (optional, None entries
    allowed) is a rest COM for the window ending at phase j, else its last transition
    point. `margins(phase, coms, accs)` (eq (1) robustness, >= 0 valid) lets the switch
    times avoid dynamic violations; `junction` is the preferred u to leave each curve.
    `strict` (with margins): every swing lies where eq (1) holds, or SwingInvalid.
    """
    phases = tuple(phases)
    K = _kinematic_list(phases, kinematic)
    start = np.asarray(c_start, float)
    if len(phases) == 1:
        goal = start if goals is None or goals[0] is None else np.asarray(goals[0], float)
        T = timing.duration(float(np.linalg.norm(goal - start)), 0.0, 0)
        return ComCurve((segment(start, goal, T),), phases, np.zeros(0), (), "2pac")
    if not inside(K[0], start, KIN_PRECONDITION_TOL):
        raise ValueError("start COM is outside the kinematic polytope of the first phase")
    wins = _make_windows(phases, transitions, goals, K)
    state = State.at_rest(start)
    T = wins[0].duration(start, timing)
    pieces, switch, t0 = [], [], 0.0
    for i, w in enumerate(wins):
        curve = attractor_curve(state, State.at_rest(w.goal), w.attractors, T)
        hull = K[_hull_index(phases, w)]
        if not inside(hull, curve.points, KIN_PRECONDITION_TOL).all():
            raise OutsidePolytope("2PAC control point outside the window's kinematic polytope")
        us, slow = _switches(curve, phases, w, K, timing, margins, strict)
        if slow > 1.0 + SLOW_TOL:
            # a curve from rest to rest keeps its control points when slowed down, so the
            # kinematic guarantees hold and accelerations only shrink
            at_rest = np.linalg.norm(state.velocity) + np.linalg.norm(state.acceleration) <= REST_TOL
            if at_rest and slow <= MAX_SLOWDOWN:
                curve = Bezier(curve.points, curve.duration * slow)
                us, slow = _switches(curve, phases, w, K, timing, margins, strict)
            if strict and slow > 1.0 + STRICT_SLOW_TOL:
                raise SwingInvalid(f"the valid swing interval is {slow:.1f}x too short")
        switch.extend(t0 + np.array(us) * curve.duration)
        if i + 1 < len(wins):
            u, state, T = _junction(curve, us[-1], wins[i + 1], K[wins[i + 1].first], timing, junction)
            if u < 1.0:
                curve = curve.split(u)[0]
        pieces.append(curve)
        t0 += curve.duration
    return ComCurve(tuple(pieces), phases, np.array(switch), tuple(transitions), "2pac")


def plan(
    phases,
    c_start,
    kinematic,
    mass: float,
    mode: str = "2pac",
    formulation: str = "qp13",
    cost=None,
    goals=None,
    timing: Timing = Timing(),
    dynamics: bool = True,
    margin: float | None = None,
    junction: float = JUNCTION,
    com_margin: float = 0.0,
    min_durations=None,
    strict: bool = False,
    within=None,
) -> ComCurve:
    """Transition points and COM trajectory for a contact sequence in one call.

    `dynamics` lets the switch times (2PAC) or the time law (quasi-static) consult eq (1)
    through `planner.centroidal.equilibrium.dynamic_margins`. The quasi-static mode asks the
    transitions for a force margin (default QS_FORCE_MARGIN of the weight per generator) so that an
    exact time law exists. `com_margin` (m) keeps the transition points that deep inside
    the static regions where reach allows (transition.deep_transition); `min_durations`
    floors the quasi-static segments' durations; `within[j]` (optional) a polytope
    transition j must lie in besides its kinematic one (transition.chain_transitions).
    """

    phases = tuple(phases)
    K = _kinematic_list(phases, kinematic)
    margins = None
    if dynamics:

        def margins(phase, coms, accs):
            return dynamic_margins(phase, coms, accs, mass)

    if mode == "quasi_static":
        m = QS_FORCE_MARGIN if margin is None else margin
        tr = chain_transitions(
            phases,
            c_start,
            K,
            mass,
            formulation,
            cost or NEAREST,
            margin=m,
            com_margin=com_margin,
            within=within,
        )
        goal = None if goals is None else goals[-1]
        return quasi_static(phases, c_start, tr, goal, timing, margins, min_durations=min_durations)
    if mode == "2pac":
        tr = chain_transitions(
            phases,
            c_start,
            K,
            mass,
            formulation,
            cost or NEAREST,
            margin=margin or 0.0,
            com_margin=com_margin,
            within=within,
        )
        return two_pac(phases, c_start, K, tr, goals, timing, margins, junction, strict)
    raise ValueError(f"unknown mode {mode!r} (quasi_static or 2pac)")
