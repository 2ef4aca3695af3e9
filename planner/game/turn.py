"""One turn of one player: plan -> 2PAC -> whole-body motion -> validation -> move record.

`attempt(ctx, spin)` plays one draw of the spinner (or an explicit move):

1. planning: the free, unblocked dots of the drawn colour ranked by
   contact_planner.rank_candidates; `max_candidates` tries of a whole-body target posture
   (each tryable dot at the point nearest the limb's home, then the centres of those that
   failed) (planner.wholebody.ik.solve_posture: all contacts, a static COM,
   joint limits, no collision with the mat, itself or the other player), accepted only
   when an independent check agrees (static margin of its COM, signed distances);
2. transition: the phases P1 (now) -> P2 (effector lifted) -> P3 (effector placed), the
   transition points (QP (13)) and the 2PAC curve (removal then creation: one window, two
   attractors), ending at rest at the target posture's COM; a free effector lands late,
   when the body is nearly in its verified target posture;
3. ik: the motion generator (planner.wholebody.motion) tracks that curve with the contacts of each
   phase, avoiding the mat, itself and the other player's current posture; when it cannot
   track the COM curve (a kinematic false positive, section 8.2) the transition points move
   toward the centre of their feasible sets and the curve is rebuilt, two rounds at most;
4. validation: eq (1) along the timed curve (dynamic-validity ratio), plus the motion's
   own figures (stance drift, COM tracking, distances), and the engine's acceptance rule.

A failure at any stage is a reason, not an exception: the caller respins.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from planner.centroidal.kinematics import heading_of, phase_polytope
from planner.characters import load_character
from planner.errors import PlannerOutcome

if TYPE_CHECKING:  # annotations only: the stages below are imported where they run
    from planner.centroidal.trajectory import ComCurve, Timing
    from planner.centroidal.validation import Validation
    from planner.characters import Character
    from planner.wholebody.collision import CollisionScene
    from planner.wholebody.motion import Motion, MotionRequest
from planner.centroidal import trajectory, validation
from planner.centroidal.bezier import Bezier
from planner.centroidal.equilibrium import static_margin, support_region
from planner.centroidal.polytopes import Polytope, box as polytope_box
from planner.centroidal.settings import JOINT_SPEED_SHARE
from planner.centroidal.transition import NEAREST, Cost
from planner.game import contact_planner as cplan, mat as matlib
from planner.game.settings import (
    COM_MARGIN,
    CONTAINING_SLACK,
    FALSE_POSITIVE_SHARES,
    KEY_BOX,
    LATE_TOUCHDOWN,
    MIN_JERK_PEAK,
    POSITION_GAP,
    POSTURE_ITERATIONS,
)

# generate_motion is called through its module (wholebody.motion.generate_motion): what the
# turn asks of the motion stage is then observable where it is defined (planner.bench.growth
# records the game's own motion requests there)
from planner.wholebody import ik, motion as wholebody_motion
from planner.wholebody.collision import CollisionScene, mat_obstacle
from planner.wholebody.motion import MotionRequest, peak_joint_acceleration, slowed, two_pac_rebuilder
from planner.wholebody.settings import MAX_OUTSIDE, PENETRATION_TOLERANCE

TIMING_KEYS = ("planning", "transition", "ik", "validation")
# a lift-and-place's reason when no COM curve keeps the swing in balance (com_curve)
UNBALANCED_SWING = "no COM trajectory in dynamic equilibrium while the limb is in the air"
LIFT_OFF = "+lift-off"  # the ctx.postures key of a move's lift-off posture (_through_lift_off)
HELD = "+held"  # a Target's `where` for its posture over the stance alone (_held_again)


class StartError(PlannerOutcome):
    """A character cannot stand on its start dots."""


def sum_timings(timings: list[dict]) -> dict:
    out = dict.fromkeys(TIMING_KEYS, 0.0)
    for t in timings:
        for k in TIMING_KEYS:
            out[k] += t.get(k, 0.0)
    out = {k: round(v, 3) for k, v in out.items()}
    out["total"] = round(sum(out[k] for k in TIMING_KEYS), 3)
    return out


def base_yaw(q) -> float:
    R = pin.Quaternion(np.asarray(q[3:7], float)).toRotationMatrix()
    return heading_of(R)


def _fk(ch, q):
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, np.asarray(q, float))
    return data


def _com(ch, q) -> np.ndarray:
    data = ch.model.createData()
    return pin.centerOfMass(ch.model, data, np.asarray(q, float)).copy()


def mat_obstacles(mat: dict):
    return (mat_obstacle(*matlib.collision_extents(mat)),)


# ---------------------------------------------------------------------------
# start


def start_player(
    ch, index: int, heading: float, mat: dict, opts: dict, taken: set, other: dict | None
) -> dict:
    """Player `index` standing on the dots nearest its reference stance at its end."""
    data = _fk(ch, ch.q_ref)
    base = ch.q_ref[:2]
    c, s = math.cos(heading), math.sin(heading)
    R2 = np.array([[c, -s], [s, c]])
    offsets = (
        np.array([data.oMf[ch.effector(e).frame_id].translation[:2] - base for e in ch.reference_contacts])
        @ R2.T
    )
    rows = range(mat["rows"] // 2) if index == 0 else range(mat["rows"] // 2, mat["rows"])
    placed = matlib.stance_on_dots(offsets, mat, rows, -1 if index == 0 else 1, taken)
    if placed is None:
        raise StartError("not enough free dots at its end of the mat")
    dots, t = placed
    q0 = ch.q_ref.copy()
    Rz = pin.utils.rpyToMatrix(0.0, 0.0, heading)
    R0 = pin.Quaternion(ch.q_ref[3:7]).toRotationMatrix()
    q0[3:7] = pin.Quaternion(Rz @ R0).coeffs()
    q0[:2] = t
    table = matlib.dot_table(mat)
    placements = {}
    for e, d, off in zip(ch.reference_contacts, dots, offsets):
        yaw_ref = heading_of(data.oMf[ch.effector(e).frame_id].rotation)
        # as near the reference stance as the dot allows
        pos = cplan.placement_on_dot(
            table[d]["position"], cplan.play_radius(ch, e, mat["dot_radius"]), t + off
        )
        placements[e] = {"position": pos.tolist(), "yaw": float(heading + yaw_ref)}
    phase = cplan.phase_of(ch, placements, heading)
    other_pair = None if other is None else (other["character"], np.array(other["q"]))
    res = _solve_posture(ch, q0, phase, mat, opts, other_pair)
    if not res[0]:
        raise StartError(f"no posture on dots {', '.join(dots)}: {res[2]}")
    q = res[1]
    contacts = dict.fromkeys(ch.effector_names)
    contacts.update(dict(zip(ch.reference_contacts, dots)))
    return {
        "index": index,
        "character": ch.name,
        "heading": float(base_yaw(q)),
        "q": q.tolist(),
        "contacts": contacts,
        "placements": placements,
        "com": _com(ch, q).tolist(),
        "fallen": False,
    }


# ---------------------------------------------------------------------------
# target posture


def _solve_posture(
    ch,
    q_init,
    phase,
    mat,
    opts,
    other_pair,
    lift=None,
    scene=None,
    hold=None,
    max_iter=POSTURE_ITERATIONS,
    region=None,
    moving=None,
    give_up_early=True,
):
    """Whole-body posture for `phase` with a static COM; (ok, q, reason).

    The COM is constrained to the static, reachable region of the phase (a margin inside
    it), not to a point: the IK picks its height.  The IK runs to its iteration limit
    without a wall-clock budget, so that the same game replays identically on any machine.
    A search from q_init that stops against a body kept clear, millimetres short of the
    contact (PostureResult.held_back), is run again with the `moving` limb unfolded to its
    reference joints (limb_at_reference): the limb then comes at the contact another way.
    `max_iter`, `region` (a COM region given instead of the phase's) and `give_up_early`
    (ik.solve_posture's) are for the offline search of planner.game.exhaustive; the game
    leaves them at their defaults.
    """

    if region is None:
        region = cplan.target_com_region(phase, phase_polytope(ch.name, phase), ch.mass, hold)
    if region is None:
        return False, None, "no static COM within reach"
    obstacles = mat_obstacles(mat)

    def solve(q_seed):
        return ik.solve_posture(
            ch.name,
            q_seed,
            phase,
            com_polytope=region,
            obstacles=obstacles,
            other=other_pair,
            lift=lift,
            max_iter=max_iter,
            time_budget=math.inf,
            scene=scene,
            give_up_early=give_up_early,
        )

    q_init = np.asarray(q_init, float)
    res = solve(q_init)
    if not res.ok and res.held_back and moving is not None:
        again = solve(limb_at_reference(ch, q_init, moving))
        res = again if again.ok else res
    if not res.ok:
        return False, None, res.reason or "no whole-body posture"
    q = np.asarray(res.q, float)
    # The engine's own acceptance, on top of the IK's: static equilibrium of the COM that
    # pinocchio computes for q, and the clearance asked of the game.
    com = _com(ch, q)
    if static_margin(phase, com, ch.mass) < 0.0:
        return False, None, "posture not in static equilibrium"
    clear = res.distances.get("other", math.inf)
    if other_pair is not None and clear < opts["clearance"] - PENETRATION_TOLERANCE:
        return False, None, f"closer than {100 * opts['clearance']:.0f} cm to the other player"
    return True, q, None


def _posture_in(ctx, q_init, phase, **kwargs):
    """_solve_posture for the player to move, on the turn's mat, against the other player."""
    return _solve_posture(
        ctx.character, q_init, phase, ctx.mat, ctx.options, ctx.other_pair, scene=ctx.scene, **kwargs
    )


def limb_at_reference(ch, q, effector: str) -> np.ndarray:
    """q with the joints of `effector`'s limb at the character's reference posture."""
    out = np.asarray(q, float).copy()
    for name in ch.effector(effector).joints:
        jm = ch.model.joints[ch.model.getJointId(name)]
        out[jm.idx_q : jm.idx_q + jm.nq] = ch.q_ref[jm.idx_q : jm.idx_q + jm.nq]
    return out


# ---------------------------------------------------------------------------
# context


@dataclass
class TurnContext:
    state: dict
    me: int
    character: Character
    player: dict
    other: dict
    mat: dict
    options: dict
    heading: float
    timings: list = field(default_factory=list)
    obstacles: tuple = ()
    scene: CollisionScene | None = None  # this player vs mat and other player
    _lift_depths: dict | None = None
    _blocked: dict = field(default_factory=dict)
    _other_placed: list | None = None  # the other player's geometries (mat.placed_geometries)
    # what a turn's second pass reuses of its first (game.play_turn): target postures by
    # (effector, dot or None for a lift), first tries of moves by (effector, dot)
    postures: dict = field(default_factory=dict)
    bases: dict = field(default_factory=dict)
    style: str = "nearest"  # the transition cost (paper section 7.3), see transition_cost

    @classmethod
    def build(cls, state: dict, me: int) -> TurnContext:
        player = state["players"][me]
        other = state["players"][1 - me]

        ch = load_character(player["character"])
        obstacles = mat_obstacles(state["mat"])
        scene = CollisionScene(ch.name, obstacles, (other["character"], np.asarray(other["q"], float)))
        return cls(
            state,
            me,
            ch,
            player,
            other,
            state["mat"],
            state["options"],
            base_yaw(player["q"]),
            obstacles=obstacles,
            scene=scene,
        )

    @property
    def other_pair(self):
        return (self.other["character"], np.asarray(self.other["q"], float))

    def phase(self):
        return cplan.phase_of(self.character, self.player["placements"], self.heading)

    def blocked(self, dot: str) -> bool:
        if dot not in self._blocked:
            if self._other_placed is None:
                self._other_placed = other_geometries(self.state, self.me)
            self._blocked[dot] = dot_blocked(self.state, self.me, dot, self._other_placed)
        return self._blocked[dot]

    def lift_depths(self) -> dict[str, float | None]:
        """Per effector in contact, how deep (m) a COM may sit in the static, reachable
        region the other contacts offer without it; None when they offer none at all."""
        if self._lift_depths is None:
            out: dict[str, float | None] = {}
            phase = self.phase()
            for e in phase.effectors:
                rest = phase.without(e)
                region = support_region(rest, self.character.mass) if len(rest) else None
                if region is None or region.empty:
                    out[e] = None
                    continue
                depth, _ = cplan.intersection_depth(region, phase_polytope(self.character.name, rest))
                out[e] = depth
            self._lift_depths = out
        return self._lift_depths

    def liftable(self) -> set[str]:
        """Effectors in contact whose removal leaves a static, reachable stance."""
        # A region of zero width (two point feet: a segment) holds a COM only exactly on
        # it: not a stance.  Ask for a COM `lift_margin` deep in it.
        margin = self.options["lift_margin"]
        return {e for e, depth in self.lift_depths().items() if depth is not None and depth >= margin}


def other_geometries(state: dict, me: int) -> list:
    """The other player's collision geometries where it stands (mat.placed_geometries)."""
    other = state["players"][1 - me]
    och = load_character(other["character"])
    return matlib.placed_geometries(och.model, och.collision_model, np.asarray(other["q"], float))


def dot_blocked(state: dict, me: int, dot: str, placed: list | None = None) -> bool:
    """Whether the other player stands over `dot` (its body in the column above it, up to
    the option block_height). `placed`: its geometries already placed (other_geometries),
    which a turn asking about several dots places once."""
    placed = other_geometries(state, me) if placed is None else placed
    return dot in matlib.blocked_by(placed, state["mat"], [dot], state["options"]["block_height"])


@dataclass
class AttemptResult:
    ok: bool
    reason: str | None
    candidates: list  # [{"dot", "result"}]
    record: dict | None = None
    player: dict | None = None
    deferred: bool = False  # a motion's remedies were left for a second pass (see _move)


# ---------------------------------------------------------------------------
# one draw


def attempt(ctx: TurnContext, spin: dict, dot: str | None = None, retries: bool = True) -> AttemptResult:
    """Play one draw. Without `retries` the remedies of a motion that cannot keep up with
    its COM curve are left out (the result says `deferred`); the same draw asked again
    with them in the same context goes on from what the first call computed."""
    timing = dict.fromkeys(TIMING_KEYS, 0.0)
    ctx.timings.append(timing)
    t0 = time.perf_counter()
    if spin["action"] == "lift":
        return _attempt_lift(ctx, spin, timing, t0, retries)
    return _attempt_place(ctx, spin, dot, timing, t0, retries)


def excluded_dots(ctx: TurnContext, effector: str, dots: list[dict]) -> dict[str, str]:
    """dot id -> why the rules forbid it to `effector`: occupied (the limb itself there
    included) or blocked by the other player."""
    occ = matlib.occupied_dots(ctx.state)
    excluded = {}
    for d in dots:
        if d["id"] in occ:
            who, e = occ[d["id"]]
            if who == ctx.me and e == effector:
                excluded[d["id"]] = f"{effector} is already there"
            else:
                whose = "its own " if who == ctx.me else "the other player's "
                excluded[d["id"]] = "occupied by " + whose + e
        elif ctx.blocked(d["id"]):
            excluded[d["id"]] = "blocked by the other player"
    return excluded


def dot_reasons(ctx: TurnContext, effector: str) -> dict[str, str | None]:
    """dot id -> why `effector` cannot go there (the rules, then the reachability LPs the
    planner runs before any posture), None for a dot it would try: what a page can show
    before the player clicks, at a fraction of a turn's cost."""
    out = {}
    for colour in ctx.mat["columns"]:
        for c in _candidates(ctx, effector, colour, None):
            out[c.dot] = c.reason
    return out


def _candidates(ctx: TurnContext, effector: str, colour: str, dot: str | None):
    ch = ctx.character
    dots = matlib.dots_of_colour(ctx.mat, colour)
    if dot is not None:
        dots = [d for d in dots if d["id"] == dot]
    excluded = excluded_dots(ctx, effector, dots)
    data = _fk(ch, ctx.player["q"])
    start = data.oMf[ch.effector(effector).frame_id].translation.copy()
    return cplan.rank_candidates(
        ch,
        ctx.player["placements"],
        ctx.heading,
        ctx.player["q"][:2],
        effector,
        dots,
        excluded,
        start,
        ctx.mat["dot_radius"],
    )


@dataclass
class Target:
    """An accepted target posture for one candidate dot."""

    dot: str
    effector: str
    phases: list  # [P1, P2, P3], or [P1, P3] when the effector was free
    q: np.ndarray
    placement: dict  # {"position", "yaw"} of the new contact
    where: str = "home"  # the contact's point on the dot: "home" or "centre" (plan_targets)


def plan_targets(
    ctx: TurnContext,
    effector: str,
    colour: str,
    dot: str | None = None,
    timing: dict | None = None,
    tried: list | None = None,
):
    """Candidates of the draw, then each accepted target posture in rank order (a generator).

    First yields the candidate list ([{"dot", "result"}], results filled in as the
    candidates are tried), then one Target per posture that passes, up to
    `max_candidates` posture tries: every tryable dot at its first point, then the centre
    of each whose posture failed (_second_position).  `tried` (a list) receives the
    candidate entries tried.
    """
    ch = ctx.character
    timing = dict.fromkeys(TIMING_KEYS, 0.0) if timing is None else timing
    t0 = time.perf_counter()
    ranked = _candidates(ctx, effector, colour, dot)
    cands = [{"dot": c.dot, "result": c.reason} for c in ranked]
    timing["planning"] += _ms(t0)
    yield cands
    current = ctx.phase()
    swing = current.without(effector) if effector in current.effectors else current
    q_now = np.asarray(ctx.player["q"], float)
    # A free effector (a hand in the air) gets a target whose COM the current stance holds
    # alone: it lands at the end of the move (_with_flight_time), so the body never shifts
    # its weight with the new contact held (see contact_planner.com_region).
    hold = current if swing is current else None
    queue = [(c, c.position, c.yaw, "home") for c in ranked if c.reason is None]
    for _ in range(ctx.options["max_candidates"]):
        if not queue:
            break
        c, pos, yaw, where = queue.pop(0)
        entry = next(x for x in cands if x["dot"] == c.dot)
        if tried is not None and entry not in tried:
            tried.append(entry)
        t1 = time.perf_counter()
        target = swing.with_contact(cplan.contact_at(ch, effector, pos, yaw, ctx.heading))
        key = (effector, c.dot, where)
        if key not in ctx.postures:
            ctx.postures[key] = _posture_in(
                ctx,
                q_now,
                target,
                hold=hold,
                # beyond the polytopes the static region alone: the whole-body IK decides reach
                region=cplan.target_com_region(target, cplan.WHOLE_SPACE, ch.mass, hold)
                if c.beyond
                else None,
                moving=effector,
            )
        ok, q_goal, why = ctx.postures[key]
        timing["planning"] += _ms(t1)
        if not ok:
            entry["result"] = why
            queue.extend(_second_position(ctx, effector, c, where))
            continue
        entry["result"] = "target posture found"
        phases = [current, swing, target] if swing is not current else [current, target]
        yield Target(c.dot, effector, phases, q_goal, {"position": pos.tolist(), "yaw": float(yaw)}, where)


def _second_position(ctx, effector: str, c, where: str) -> list:
    """[(candidate, position, yaw, "centre")]: where a dot whose posture failed at the point
    nearest the limb's home is tried again, after every dot's first try and within the same
    budget -- its centre, which leaves the contact the most room and the body another
    stance (none when the home point is the centre, or for a second try)."""
    if where != "home":
        return []
    centre = matlib.dot_position(ctx.mat, c.dot) * np.array([1.0, 1.0, 0.0])
    if np.linalg.norm(centre - c.position) <= POSITION_GAP:
        return []
    yaw = cplan.contact_yaw(ctx.character, effector, centre, ctx.player["q"][:2], ctx.heading)
    return [(c, centre, yaw, "centre")]


def _attempt_place(ctx, spin, dot, timing, t0, retries) -> AttemptResult:
    e = spin["effector"]
    tried: list[dict] = []
    gen = plan_targets(ctx, e, spin["colour"], dot, timing, tried)
    cands = next(gen)
    if not any(c["result"] is None for c in cands):
        why = (
            "no free dot of that colour"
            if all("reach" not in c["result"] for c in cands)
            else "no reachable dot of that colour"
        )
        return AttemptResult(False, why, cands)
    q_now = np.asarray(ctx.player["q"], float)
    last_reason, deferred = None, False
    for target in gen:
        entry = next(x for x in cands if x["dot"] == target.dot)
        move = _move(ctx, target.phases, q_now, target.q, e, timing, (e, target.dot, target.where), retries)
        if not move.ok and (move.reason or "").startswith(UNBALANCED_SWING):
            target, move = _held_again(ctx, target, q_now, timing, retries, (target, move))
        if not move.ok:
            entry["result"] = last_reason = move.reason
            deferred |= move.deferred
            continue
        entry["result"] = "moved"
        contacts = dict(ctx.player["contacts"])
        contacts[e] = target.dot
        placements = {k: v for k, v in ctx.player["placements"].items() if k != e}
        placements[e] = target.placement
        assert move.record is not None  # an ok move has its record
        move.record["dot"] = target.dot
        return AttemptResult(True, None, cands, move.record, _moved(ctx, move.record, contacts, placements))
    if last_reason is None:
        # the nearest candidate's reason is the one a player wants to read
        last_reason = tried[0]["result"] if tried else "no whole-body posture"
    return AttemptResult(False, last_reason, cands, deferred=deferred)


def _held_again(ctx, target: Target, q_now, timing, retries, failed: tuple) -> tuple:
    """(target, move) of a lift-and-place whose swing has no COM curve in balance, tried once
    more from a target posture whose COM the swing stance holds alone (`failed`, the first
    try's pair, when that posture or its move fails too, unless the move's remedies are
    deferred).

    The first target's COM is static on all its contacts, the new one included; when the
    kinematic polytope of that posture does not meet the static region of the limbs left
    standing, no transition point lies in both, and neither 2PAC nor the quasi-static detour
    has a swing phase in balance. A target balanced on the stance alone holds such a point
    by construction: its own COM (as for a free hand, plan_targets' `hold`). Its COM region
    leaves the polytopes out (the sampled approximation that did not meet the stance's
    region): the whole-body IK decides reach. Measured on the 312 first-pass draws of the
    bench's seeds 0-5 replayed on their own states: 3 of the 9 HyQ draws refused for an
    unbalanced swing answered, 4 more left to the second pass (1 answered there), none lost."""
    if len(target.phases) != 3:
        return failed
    ch = ctx.character
    swing, goal = target.phases[1], target.phases[2]
    t1 = time.perf_counter()
    key = (target.effector, target.dot, target.where + HELD)
    if key not in ctx.postures:
        region = cplan.com_region(goal, cplan.WHOLE_SPACE, ch.mass, hold=swing)
        ctx.postures[key] = (
            _posture_in(ctx, q_now, goal, region=region, moving=target.effector)
            if region is not None
            else (False, None, "no COM over the stance within reach")
        )
    ok, q_goal, _ = ctx.postures[key]
    timing["planning"] += _ms(t1)
    if not ok:
        return failed
    held = dataclasses.replace(target, q=q_goal, where=target.where + HELD)
    move = _move(ctx, held.phases, q_now, held.q, target.effector, timing, key, retries)
    # a deferred move is the second pass's to remedy (game.play_turn), from this posture
    return (held, move) if move.ok or move.deferred else failed


def _attempt_lift(ctx, spin, timing, t0, retries) -> AttemptResult:
    e = spin["effector"]
    current = ctx.phase()
    rest = current.without(e)
    q_now = np.asarray(ctx.player["q"], float)
    cands: list[dict] = []
    if (e, None) not in ctx.postures:
        ctx.postures[(e, None)] = _posture_in(ctx, q_now, rest, lift=e)
    ok, q_goal, why = ctx.postures[(e, None)]
    timing["planning"] += _ms(t0)
    if not ok:
        return AttemptResult(False, why, cands)
    move = _move(ctx, [current, rest], q_now, q_goal, e, timing, (e, None), retries)
    if not move.ok:
        return AttemptResult(False, move.reason, cands, deferred=move.deferred)
    contacts = dict(ctx.player["contacts"])
    contacts[e] = None
    placements = {k: v for k, v in ctx.player["placements"].items() if k != e}
    assert move.record is not None  # an ok move has its record
    move.record["dot"] = None
    return AttemptResult(True, None, cands, move.record, _moved(ctx, move.record, contacts, placements))


def _moved(ctx, record, contacts, placements) -> dict:
    """The player after its move: the motion's last frame is the posture it ends in."""
    q_end = record["motion"]["q"][-1]
    return dict(
        ctx.player,
        q=q_end,
        contacts=contacts,
        placements=placements,
        com=record["motion"]["com"][-1],
        heading=float(base_yaw(q_end)),
    )


@dataclass
class _Move:
    ok: bool
    reason: str | None
    record: dict | None
    deferred: bool = False  # its remedies were not tried (see _move)


def _ms(t0: float) -> float:
    return 1000.0 * (time.perf_counter() - t0)


def _slower(ctx, request, phases, c0, K, goals, timing_law, effector, q_now, factor, timing, current):
    """(curve, motion, validation) of the move at 1/factor of its pace when that motion
    tracks, else `current`."""

    ch = ctx.character
    t1 = time.perf_counter()
    slow = dataclasses.replace(timing_law, speed=timing_law.speed / factor)
    curve, val, _ = com_curve(
        ch, phases, c0, K, goals, slow, effector, q_now, transition_cost(ctx, goals[-1])
    )
    timing["transition"] += _ms(t1)
    if curve is None:
        return current
    t2 = time.perf_counter()
    motion = wholebody_motion.generate_motion(slowed(request, curve, factor), scene=ctx.scene)
    timing["ik"] += _ms(t2)
    return (curve, motion, val) if motion.ok else current


@dataclass
class _Base:
    """A move's COM curve and the motion tracked along it at the first try, with what a
    retry needs to rebuild either."""

    request: MotionRequest
    phases: list
    c0: np.ndarray
    K: list
    goals: list
    timing_law: Timing
    curve: ComCurve
    motion: Motion
    val: Validation

    @property
    def retryable(self) -> bool:
        """A motion that could not keep up with its curve: what _retried remedies."""
        return not self.motion.ok and (self.motion.reason or "").startswith(
            ("COM tracking", "COM height tracking")
        )


def _base_motion(ctx, phases, q_now, q_goal, effector, timing):
    """_Base of the move from q_now to q_goal through `phases`, or a failed _Move when it
    has no COM curve."""

    ch = ctx.character
    t1 = time.perf_counter()
    K = [phase_polytope(ch.name, p) for p in phases]
    c0 = _com(ch, q_now)
    c_goal = _com(ch, q_goal)
    K[0] = _containing(K[0], c0)
    K[-1] = _containing(K[-1], c_goal)
    # Section 6.4.2: the duration also follows the whole-body distance between the start
    # and goal configurations, weighted by the joints' velocity limits, so that the
    # whole-body motion can keep up with the COM curve.
    cfg = ch.config.get("motion", {})
    joint_time = trajectory.configuration_time(
        ch.model, q_now, q_goal, joint_share=float(cfg.get("joint_speed_share", JOINT_SPEED_SHARE))
    )
    timing_law = trajectory.Timing(speed=ctx.options["speed"], configuration_time=joint_time)
    timing_law = _with_swing_time(timing_law, phases, effector)
    goals = [None] * (len(phases) - 1) + [c_goal]
    curve, val, why = com_curve(
        ch, phases, c0, K, goals, timing_law, effector, q_now, transition_cost(ctx, c_goal)
    )
    lifted = curve is None and len(phases) == 3 and (why or "").startswith(UNBALANCED_SWING)
    if lifted:
        curve, val = _lift_off_curve(ctx, phases, c0, K, goals, timing_law, effector, q_now) or (None, None)
    timing["transition"] += _ms(t1)
    if curve is None:
        return _Move(False, why, None)
    t2 = time.perf_counter()
    request = MotionRequest(
        character=ch.name,
        q_start=q_now,
        curve=curve,
        q_goal=q_goal,
        rate=float(ctx.options["motion_rate"]),
        obstacles=ctx.obstacles,
        other=ctx.other_pair,
    )
    motion = wholebody_motion.generate_motion(request, scene=ctx.scene)
    timing["ik"] += _ms(t2)
    if lifted and not motion.ok:
        # what the turn remedies next is the missing balanced swing (_held_again)
        return _Move(False, why, None)
    base = _Base(request, phases, c0, K, goals, timing_law, curve, motion, val)
    return _through_lift_off(ctx, base, effector, q_now, timing) if not lifted else base


def _retried(ctx, base: _Base, effector, q_now, timing):
    """(curve, motion, validation, slowed_from) after the remedies for a motion that
    cannot keep up with its COM curve; slowed_from is the reason the motion at the full
    pace failed when the slow retry is the one returned, else None."""

    ch = ctx.character
    curve, motion, val = base.curve, base.motion, base.val
    phases, c0, K, timing_law = base.phases, base.c0, base.K, base.timing_law
    # Section 8.2: a motion that cannot track its COM curve means a kinematic false
    # positive at a transition point; move the points toward the centre of what they must
    # lie in and rebuild the 2PAC curve, a bounded number of rounds (counted, not timed).
    # Other failures (collisions, drift) are not what this remedies: measured, retrying
    # them tripled the slowest turns and rescued none.
    for share in FALSE_POSITIVE_SHARES:
        if motion.ok or not curve.transitions or not (motion.reason or "").startswith("COM tracking"):
            break
        t1 = time.perf_counter()
        moved = _toward_centres(curve, K, ch.mass, share)
        rebuilt = None
        if moved is not None:
            rebuilt = two_pac_rebuilder(curve, c0, K, ch.mass, goals=base.goals, timing=timing_law)(moved)
        timing["transition"] += _ms(t1)
        if rebuilt is None:
            break
        if len(phases) == 2 and len(phases[1]) > len(phases[0]):
            rebuilt = _with_flight_time(rebuilt, ch, q_now, phases[1].contact(effector), timing_law)
        rebuilt_val = validation.validate(rebuilt, ch.mass)
        if not rebuilt_val.valid.all():
            break  # the remedy must not trade tracking for a swing out of balance
        t2 = time.perf_counter()
        retry = wholebody_motion.generate_motion(
            dataclasses.replace(base.request, curve=rebuilt), scene=ctx.scene
        )
        timing["ik"] += _ms(t2)
        # the motion tracked further along its curve is the better failure
        if retry.ok or len(retry.times) > len(motion.times):
            curve, motion, val = rebuilt, retry, rebuilt_val
    # A body that cannot keep up with its COM curve often can at a slower pace: one retry
    # at [motion] slow_retry times the duration, played only if every frame of it is in
    # dynamic balance (measured on seeds 0-5 x 15 Talos-HyQ turns: 46.6 % of spins answered
    # against 40.5 %, falls 3 -> 1, the physics figures unchanged; accepting any tracked
    # retry answered 50 % but let 80 % of moves be fully valid against 86 %).
    slow_retry = float(ch.config.get("motion", {}).get("slow_retry", 0.0))
    slowed_from = None
    if not motion.ok and slow_retry > 1.0:
        slowed_from = motion.reason
        curve, motion, val = _slower(
            ctx,
            base.request,
            phases,
            c0,
            K,
            base.goals,
            timing_law,
            effector,
            q_now,
            slow_retry,
            timing,
            (curve, motion, val),
        )
        if not motion.ok:
            slowed_from = None
    return curve, motion, val, slowed_from


def _lift_off_curve(ctx, phases, c0, K, goals, timing_law, effector, q_now):
    """(curve, validation) of a lift-and-place through a lift-off posture, or None when
    there is no such posture or no curve through it.

    The kinematic polytopes, sampled approximations, may place the first transition point
    where no posture holding every old contact reaches (section 8.2's false positive: the
    body, pinned by its stance with joints at their limits, then lags its curve), or meet
    the swing stance's static region nowhere (no curve in balance while the limb is up). A
    whole-body posture with those contacts held and its COM over the swing stance alone is
    a point the body does reach; the swing phase's curve is kept within KEY_BOX of it, so
    both transition points are where the body was shown to stand, and the COM waits there
    while the limb is in the air."""
    ch = ctx.character
    key = (effector, LIFT_OFF)
    if key not in ctx.postures:
        region = cplan.com_region(phases[0], cplan.WHOLE_SPACE, ch.mass, hold=phases[1])
        ctx.postures[key] = (
            _posture_in(ctx, q_now, phases[0], region=region)
            if region is not None
            else (False, None, "no COM over the stance")
        )
    ok, q_key, _ = ctx.postures[key]
    if not ok:
        return None
    c_key = _com(ch, q_key)
    box = polytope_box(c_key - KEY_BOX, c_key + KEY_BOX)
    K = [_containing(k, c_key) for k in K]
    K[1] = K[1].intersect(box)
    cost = transition_cost(ctx, goals[-1])
    curve, val, _ = com_curve(ch, phases, c0, K, goals, timing_law, effector, q_now, cost, within=(box, box))
    return None if curve is None else (curve, val)


def _through_lift_off(ctx, base: _Base, effector, q_now, timing) -> _Base:
    """The base, or its lift-and-place through a lift-off posture (_lift_off_curve) when the
    body could not follow the first curve and can follow that one."""
    if not base.retryable or len(base.phases) != 3:
        return base
    t1 = time.perf_counter()
    keyed = _lift_off_curve(ctx, base.phases, base.c0, base.K, base.goals, base.timing_law, effector, q_now)
    timing["transition"] += _ms(t1)
    if keyed is None:
        return base
    t2 = time.perf_counter()
    motion = wholebody_motion.generate_motion(
        dataclasses.replace(base.request, curve=keyed[0]), scene=ctx.scene
    )
    timing["ik"] += _ms(t2)
    return dataclasses.replace(base, curve=keyed[0], motion=motion, val=keyed[1]) if motion.ok else base


def _move(ctx, phases, q_now, q_goal, effector, timing, key=None, retries=True) -> _Move:
    """2PAC curve and whole-body motion from q_now to q_goal through `phases`.

    Without `retries`, a motion that cannot keep up with its curve is not remedied: the
    _Move says it may be (`deferred`), and its first try is kept in the context under
    `key`, so that asking again with retries goes on from it (see game.play_turn's two
    passes)."""

    ch = ctx.character
    base = ctx.bases.get(key) if key is not None else None
    if base is None:
        base = _base_motion(ctx, phases, q_now, q_goal, effector, timing)
        if key is not None:
            ctx.bases[key] = base
    if isinstance(base, _Move):
        return base
    curve, motion, val, slowed_from = base.curve, base.motion, base.val, None
    if base.retryable:
        if not retries:
            return _Move(False, motion.reason, None, deferred=True)
        curve, motion, val, slowed_from = _retried(ctx, base, effector, q_now, timing)
    if not motion.ok:
        return _Move(False, motion.reason or "the motion could not be tracked", None)

    t3 = time.perf_counter()
    frames = validation.validate_motion(motion.times, motion.com, motion.contacts, phases, ch.mass)
    timing["validation"] += _ms(t3)
    fs = frames.summary()
    if slowed_from is not None and fs["invalid_frames"]:
        return _Move(False, slowed_from, None)
    why = _balance_fault(frames, fs) or _jerk_fault(ch, motion)
    if why is not None:
        return _Move(False, why, None)
    figures = _validation_figures(val, fs, curve, motion)
    return _Move(True, None, _move_record(ctx, phases, curve, motion, figures))


def _validation_figures(val, fs: dict, curve, motion) -> dict:
    """The move record's `validation`: the curve's and the frames' figures, the motion's
    quality (non-finite figures as None)."""
    qf = motion.quality
    figures = {
        "dynamic_validity": float(val.ratio),
        "frames_valid": fs["frames_valid"],
        "swing_frames_valid": fs["swing_frames_valid"],
        "invalid_frames": fs["invalid_frames"],
        "worst_frame_margin": fs["worst_margin"],
        "worst_frame_outside": fs["worst_outside"],
        "worst_frame_time": fs["worst_time"],
        "min_transition_depth": float(min([t.depth for t in curve.transitions] or [math.inf])),
        "com_curve": curve.mode,
        "min_distance_other": qf["min_distance_other"],
        "min_distance_mat": qf["min_distance_mat"],
        "min_distance_self": qf["min_distance_self"],
        "max_stance_drift": qf["max_stance_drift"],
        "max_com_error": qf["max_com_error"],
        "touchdown_error": qf["touchdown_error"],
        "joint_limit_margin": qf["joint_limit_margin"],
        "collisions": bool(qf["any_collision"]),
        "collision_frames": int(qf["collisions"]),
        "max_slack": float(max([t.slack for t in curve.transitions] or [0.0])),
        "duration": float(curve.duration),
    }
    figures = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in figures.items()}
    return figures


def _move_record(ctx, phases, curve, motion, figures: dict) -> dict:
    """The played move as the record keeps it: phases, transitions, COM curve, frames."""
    return {
        "phases": [_phase_json(p) for p in phases],
        "transitions": [
            {
                "point": t.point.tolist(),
                "slack": float(t.slack),
                "depth": None if not math.isfinite(t.depth) else float(t.depth),
            }
            for t in curve.transitions
        ],
        "com_curve": {
            "pieces": [
                {"control_points": p.points.tolist(), "duration": float(p.duration)} for p in curve.pieces
            ],
            "switch_times": np.asarray(curve.switch_times).tolist(),
        },
        "motion": {
            "rate": ctx.options["motion_rate"],
            "times": np.asarray(motion.times).tolist(),
            "curve_times": np.asarray(motion.curve_times).tolist(),
            "q": np.asarray(motion.q).tolist(),
            "com": np.asarray(motion.com).tolist(),
            "contacts": [list(c) for c in motion.contacts],
        },
        "validation": figures,
    }


def _jerk_fault(ch, motion) -> str | None:
    """Why the motion's joints accelerate too hard to play, or None: the bound the motion
    generator retimes the frames to meet ([motion] joint_acceleration) is one the engine
    holds every move to (the retiming may fall short of it: measured on the 265 draws of
    the bench's Talos-HyQ seeds 0-3 replayed, 1 move at 41 rad/s^2, whose draw then went
    to its next dot)."""

    limit = float(ch.config.get("motion", {}).get("joint_acceleration", 0.0))
    if limit <= 0.0:
        return None
    peak = peak_joint_acceleration(ch.model, np.asarray(motion.q), np.asarray(motion.times))
    return f"joint accelerations of {peak:.0f} rad/s^2 (at most {limit:.0f})" if peak > limit else None


def _balance_fault(frames, fs) -> str | None:
    """Why the motion's own frames are not physically valid enough to play, or None."""
    if fs["worst_outside"] > MAX_OUTSIDE:
        k = int(np.argmax(frames.outside))
        where = "while the limb is in the air" if frames.swing[k] else "with every contact held"
        return (
            f"the body's COM leaves its support by {1000 * fs['worst_outside']:.0f} mm "
            f"{where} (t = {frames.times[k]:.2f} s)"
        )
    if fs["invalid_frames"]:
        return (
            f"the motion is out of dynamic balance on {fs['invalid_frames']} frames "
            f"(worst at t = {fs['worst_time']:.2f} s)"
        )
    return None


def transition_cost(ctx, c_goal):
    """The transition points' cost of the move's style (transition.Cost): 'nearest' (the
    game's default), 'tired' (least travel toward the goal COM), 'groovy' (largest sideways
    swing), 'lowest', 'right' (to the character's right, from its heading)."""

    if ctx.style == "nearest":
        return NEAREST
    heading = np.array([math.cos(ctx.heading), math.sin(ctx.heading), 0.0])
    return Cost(ctx.style, goal=np.asarray(c_goal, float), heading=heading)


def com_margin(ch) -> float:
    return float(ch.config.get("transition", {}).get("com_margin", COM_MARGIN))


def com_curve(ch, phases, c0, K, goals, timing_law, effector, q_now, cost=None, within=None):
    """(curve, its validation, None) or (None, None, why): the move's COM curve, in dynamic
    equilibrium (eq (1)) at every sample for the contacts active there.

    2PAC first, its transition points `com_margin` deep in their static regions and the
    swing placed where the curve keeps eq (1) (trajectory.two_pac, strict). When the 2PAC
    curve passes too far from its attractors for any swing to be valid, or leaves the
    kinematic polytopes on its way, the quasi-static
    detour of section 5.2: the COM goes to the first transition point, stops, the effector
    lifts, the COM moves to the second point while it is in the air (both points are deep
    in the swing phase's convex static region, so the segment is too), then on to the goal.
    `within`: per transition, a polytope it must lie in besides its kinematic one.
    """

    creation = len(phases) == 2 and len(phases[1]) > len(phases[0])
    # a free hand lands late, on a target whose COM the stance holds alone (plan_targets):
    # its curve stays in the stance's region by the convex hull, so no point needs depth
    margin = 0.0 if creation else com_margin(ch)

    def finish(curve):
        if creation:
            curve = _with_flight_time(curve, ch, q_now, phases[1].contact(effector), timing_law)
        val = validation.validate(curve, ch.mass)
        return (curve, val) if val.valid.all() else (None, None)

    try:
        curve, val = finish(
            trajectory.plan(
                phases,
                c0,
                K,
                ch.mass,
                mode="2pac",
                goals=goals,
                timing=timing_law,
                com_margin=margin,
                strict=True,
                cost=cost,
                within=within,
            )
        )
        if curve is not None:
            return curve, val, None
    except (trajectory.SwingInvalid, trajectory.OutsidePolytope):
        # a 2PAC curve whose control points leave the kinematic polytopes (the attractors
        # pull the curve past a corner of them) still has the detour, whose segments join
        # points inside them: measured on 265 draws of the bench's Talos-HyQ seeds 0-3
        # replayed, 6 more answered (HyQ), none lost, every frame valid
        pass
    except ValueError as exc:
        return None, None, f"no COM trajectory: {exc}"
    segments = len(phases)
    detour_law = dataclasses.replace(timing_law, configuration_time=timing_law.configuration_time / segments)
    floors = [0.0] * segments
    if len(phases) == 3:
        floors[1] = timing_law.min_swing / timing_law.speed
    try:
        curve, val = finish(
            trajectory.plan(
                phases,
                c0,
                K,
                ch.mass,
                mode="quasi_static",
                goals=goals,
                timing=detour_law,
                com_margin=margin,
                min_durations=floors,
                cost=cost,
                within=within,
            )
        )
    except (ValueError, trajectory.OutsidePolytope) as exc:
        return None, None, f"no COM trajectory: {exc}"
    if curve is None:
        return None, None, UNBALANCED_SWING
    return curve, val, None


def _toward_centres(curve, K, mass, share):
    """The curve's transition points moved `share` of the way toward the deepest point of
    the set each must lie in: the static region of the phase with fewer contacts and the
    kinematic polytopes of the two phases it joins.  None when a set is empty."""

    phases = curve.phases
    out = []
    for j, t in enumerate(curve.transitions):
        fewer = phases[j] if len(phases[j]) <= len(phases[j + 1]) else phases[j + 1]
        region = support_region(fewer, mass)
        if region.empty:
            return None
        both = Polytope(np.vstack([K[j].A, K[j + 1].A]), np.concatenate([K[j].b, K[j + 1].b]))
        depth, centre = cplan.intersection_depth(region, both)
        if centre is None or depth < 0.0:
            return None
        out.append(t.point + share * (centre - t.point))
    return np.array(out)


def _containing(polytope, com):
    """The kinematic polytope grown (faces pushed out) just enough to hold `com`.

    The polytopes are sampled approximations, and a point contact's one turns with the
    base heading, which each move changes a little: the posture the character stands in
    (or the target just solved) proves its COM reachable even when it falls a few
    millimetres outside.  Without this, 2PAC refuses to start from where the body is.
    """

    b = np.maximum(polytope.b, polytope.A @ np.asarray(com, float) + CONTAINING_SLACK)
    return Polytope(polytope.A, b, polytope.vertices)


def _with_swing_time(timing_law, phases, effector):
    """A move that lifts `effector` and puts it down elsewhere (removal then creation)
    keeps it in the air long enough for its peak speed to stay at the nominal effector
    speed.

    2PAC gives the swing phase only `min_swing` (0.4 s) whatever the distance: a foot
    crossing 35-50 cm of mat then peaks at 1.6-2.3 m/s, the swing leg lags its curve by
    up to 10 cm and the rest of the body, pinned by the stance contacts and by the
    thigh-to-thigh or knee-to-forearm clearance it already stands at, cannot follow the
    COM (measured on the failing moves of the bench games: slowing whole curves 2-4x made
    some of them trackable; a longer swing alone costs far less time). Only the swing
    phase lengthens, within the window's duration, and 2PAC still places it where the
    curve keeps the swing phase's dynamic margins.
    """
    if len(phases) != 3 or effector not in phases[0].effectors or effector not in phases[2].effectors:
        return timing_law
    travel = float(
        np.linalg.norm(phases[2].contact(effector).translation - phases[0].contact(effector).translation)
    )
    swing = MIN_JERK_PEAK * travel / timing_law.effector_speed
    return dataclasses.replace(timing_law, min_swing=max(timing_law.min_swing, swing))


def _with_flight_time(curve, ch, q_now, contact, timing_law):
    """Give a free effector (a hand that was not on the mat) time to fly to its dot, and
    land it when the body is (nearly) in the target posture.

    For a creation alone, 2PAC creates the contact as early as the kinematic polytopes
    allow -- often at t = 0.  Those polytopes are sampled approximations (the paper's
    kinematic false positives, section 8.2): a hand on the mat "reachable" with the COM
    still at standing height, so the body would have to crouch with the hand held on its
    dot, which the whole-body motion then cannot track.  Creating the contact later is
    always kinematically valid (the sub-curve after any later instant has its control
    points in the convex hull of the earlier one's, inside the same polytope), and near the
    end of the curve the body is close to the target posture, which the whole-body IK has
    verified with that contact.  The target's COM is static on the stance alone (see
    plan_targets), so the swing itself needs no support from the new contact.  The whole
    curve slows down (same control points, longer pieces: it still starts and ends at
    rest) when the move is too short for the flight.
    """

    spec = ch.effector(contact.effector)
    start = _fk(ch, q_now).oMf[spec.frame_id].translation
    dist = float(np.linalg.norm(contact.translation - start))
    flight = max(timing_law.min_swing, dist / timing_law.effector_speed) / timing_law.speed
    scale = max(1.0, flight / (LATE_TOUCHDOWN * curve.duration))
    pieces = tuple(Bezier(p.points, p.duration * scale) for p in curve.pieces)
    duration = curve.duration * scale
    switch = np.maximum(np.asarray(curve.switch_times, float) * scale, max(flight, LATE_TOUCHDOWN * duration))
    return dataclasses.replace(curve, pieces=pieces, switch_times=switch)


def _phase_json(phase) -> list[dict]:
    return [
        {
            "effector": c.effector,
            "rotation": c.rotation.tolist(),
            "translation": c.translation.tolist(),
            "points": c.points.tolist(),
            "friction": c.friction,
        }
        for c in phase.contacts
    ]
