"""An offline, exhaustive planner for one draw: is the draw possible at all?

The game's planner (planner.game.turn) answers a draw within a bounded effort: the dots of the
colour that the reachability LPs accept (and, for a point-foot character, those they reject
that a static COM and the limbs' lengths allow), at most `max_candidates` posture tries, two
contact positions per dot (the point nearest the limb's home, then the centre), one posture
seed, POSTURE_ITERATIONS Gauss-Newton iterations.  When it fails, the draw may be impossible
or the planner may have missed it.  `solve_exhaustively` separates the two cases by searching
much harder under the same rules:

- every dot of the colour that the rules allow (occupied and blocked dots are excluded
  exactly as the game excludes them, turn.excluded_dots), those the LPs reject included;
- several contact positions on each dot: the game's point (nearest the limb's home), the
  centre, and POSITIONS_ON_CIRCLE points on the circle the contact may sit on;
- several deterministic posture seeds (see _seeds) and EXHAUSTIVE_ITERATIONS iterations of the
  game's own posture search (turn._solve_posture, with its acceptance checks, but without the
  game's early stops of searches that look bound to fail: give_up_early=False); where the
  kinematic polytopes see no static COM within reach (they are approximations), the COM
  region is the static one alone, and the whole-body IK decides reachability;
- for each posture found, the game's motion stage with every remedy (turn._move with
  retries), whose acceptance is the game's.

The first move that passes makes the draw solvable.  Unsolvable draws come with the
furthest stage any try reached (see STAGES), which is what the bench groups.  The search
is bounded only by these counts, never by a clock, so it is deterministic.  A draw the
exhaustive planner cannot solve is "impossible" only up to this search: a sound bound
(limb lengths) proves some dots out of reach, the others were searched hard, not proven.
"""

from __future__ import annotations

import copy
import json
import math
import zlib
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.centroidal.kinematics import phase_polytope
from planner.game import contact_planner as cplan, mat as matlib, turn
from planner.game.settings import (
    EXHAUSTIVE_ITERATIONS,
    PERTURBATION_RAD,
    PERTURBATIONS,
    POSITION_GAP,
    POSITIONS_ON_CIRCLE,
    SAME_POSTURE,
)

# Stages of a try, in the order a draw gets through them; an unsolvable draw's reason
# starts with the furthest one reached.
STAGES = ("rules", "out of reach", "no static COM", "no posture", "no motion")


@dataclass(frozen=True)
class ExhaustiveResult:
    solvable: bool
    dot: str | None  # the dot of the move found (None for a lift or no move)
    reason: str | None  # for an unsolvable draw: "<stage>: <detail>" (see STAGES)
    tries: tuple = ()  # (dot, "position/seed" or "-", result) of every try, in order


def solve_exhaustively(state: dict, spin: dict) -> ExhaustiveResult:
    """Search hard for a move answering `spin` (a draw: effector, colour, action) for the
    player to move in `state`.  `state` is not changed."""
    ctx = turn.TurnContext.build(copy.deepcopy(state), state["to_move"])
    if spin["action"] == "lift":
        return _solve_lift(ctx, spin)
    return _solve_place(ctx, spin)


# ---------------------------------------------------------------------------
# placing an effector on a dot


def _solve_place(ctx, spin) -> ExhaustiveResult:
    ch, e = ctx.character, spin["effector"]
    dots = matlib.dots_of_colour(ctx.mat, spin["colour"])
    excluded = turn.excluded_dots(ctx, e, dots)
    tries = [(d, "-", why) for d, why in excluded.items()]
    allowed = [d for d in dots if d["id"] not in excluded]
    current = ctx.phase()
    swing = current.without(e) if e in current.effectors else current
    if not allowed:
        return ExhaustiveResult(
            False, None, "rules: every dot of the colour is taken or blocked", tuple(tries)
        )
    if not len(swing):
        return ExhaustiveResult(False, None, "no static COM: no contact left to stand on", tuple(tries))
    q_now = np.asarray(ctx.player["q"], float)
    start = turn._fk(ch, q_now).oMf[ch.effector(e).frame_id].translation
    allowed.sort(key=lambda d: (float(np.linalg.norm(np.asarray(d["position"])[:2] - start[:2])), d["id"]))
    rng = np.random.default_rng(_draw_seed(ctx.state, spin))
    perturbations = [rng.normal(0.0, PERTURBATION_RAD, ch.model.nq - 7) for _ in range(PERTURBATIONS)]
    best = (0, "")  # furthest stage reached, its detail
    for d in allowed:
        far = cplan.out_of_reach(ch, e, swing, d["position"], ctx.mat["dot_radius"])
        if far is not None:
            tries.append((d["id"], "-", far))
            best = _further(best, 1, f"{d['id']} {far}")
            continue
        for pos_name, pos in _positions(ctx, e, d):
            found, stage, detail = _try_position(
                ctx, e, d["id"], pos_name, pos, current, swing, perturbations, tries
            )
            if found:
                return ExhaustiveResult(True, d["id"], None, tuple(tries))
            best = _further(best, stage, f"{d['id']}: {detail}")
    return ExhaustiveResult(False, None, f"{STAGES[best[0]]}: {best[1]}", tuple(tries))


def _try_position(ctx, e, dot, pos_name, pos, current, swing, perturbations, tries):
    """(found, furthest stage, its detail) of the tries of one contact position."""
    ch = ctx.character
    yaw = cplan.contact_yaw(ch, e, pos, ctx.player["q"][:2], ctx.heading)
    target = swing.with_contact(cplan.contact_at(ch, e, pos, yaw, ctx.heading))
    hold = current if swing is current else None
    region = _com_region(ch, target, hold)
    if region is None:
        tries.append((dot, pos_name, "no static COM on the new stance"))
        return False, 2, "no static COM on the new stance"
    phases = [current, swing, target] if swing is not current else [current, target]
    stage, detail = 3, ""
    goals = []
    for seed_name, q_seed in _seeds(ctx, e, current, target, perturbations):
        ok, q_goal, why = turn._posture_in(
            ctx, q_seed, target, max_iter=EXHAUSTIVE_ITERATIONS, give_up_early=False, region=region
        )
        name = f"{pos_name}/{seed_name}"
        if not ok:
            tries.append((dot, name, why))
            detail = detail or why
            continue
        if any(np.max(np.abs(q_goal - g)) < SAME_POSTURE for g in goals):
            tries.append((dot, name, "same posture as an earlier seed"))
            continue
        goals.append(q_goal)
        move = _motion(ctx, phases, q_goal, e)
        tries.append((dot, name, "moved" if move.ok else move.reason))
        if move.ok:
            return True, 4, None
        if stage < 4:
            stage, detail = 4, move.reason
    return False, stage, detail


def _further(best, stage, detail):
    """The furthest (stage, detail) so far; on a tie the first (the nearest dot's)."""
    return (stage, detail) if stage > best[0] else best


def _com_region(ch, target, hold):
    """The COM region of the target posture: the game's (static and within the kinematic
    polytopes, on the stance alone when a free limb lands) when it is not empty, else the
    static one alone -- the polytopes are sampled approximations, so the whole-body IK,
    not them, decides what is out of reach here.  None when no COM is static."""

    for K in (phase_polytope(ch.name, target), cplan.WHOLE_SPACE):
        region = cplan.target_com_region(target, K, ch.mass, hold)
        if region is not None:
            return region
    return None


def _positions(ctx, e, dot):
    """(name, point) of the contact positions tried on a dot: the game's, the centre, and
    points of the circle the contact frame may sit on (contact_planner.play_radius), POSITION_GAP apart
    at least."""
    ch = ctx.character
    centre = np.asarray(dot["position"], float)
    play = cplan.play_radius(ch, e, ctx.mat["dot_radius"])
    home = cplan.home_position(ch, e, ctx.player["q"][:2], ctx.heading)
    out = [
        ("home", cplan.placement_on_dot(centre, play, home)),
        ("centre", np.array([centre[0], centre[1], 0.0])),
    ]
    for k in range(POSITIONS_ON_CIRCLE):
        a = ctx.heading + 2.0 * math.pi * k / POSITIONS_ON_CIRCLE
        out.append(
            (f"circle{k}", np.array([centre[0] + play * math.cos(a), centre[1] + play * math.sin(a), 0.0]))
        )
    kept = []
    for name, p in out:
        if all(np.linalg.norm(p - q) > POSITION_GAP for _, q in kept):
            kept.append((name, p))
    return kept


# ---------------------------------------------------------------------------
# lifting an effector


def _solve_lift(ctx, spin) -> ExhaustiveResult:
    """The game's lift (the posture with the limb clear of the mat, then the motion), with
    more seeds and iterations.  The rule comes first: a lift needs static support without
    the limb (TurnContext.liftable)."""
    ch, e = ctx.character, spin["effector"]
    if ctx.player["contacts"].get(e) is None:
        return ExhaustiveResult(False, None, f"rules: {e} is not on the mat")
    if e not in ctx.liftable():
        return ExhaustiveResult(False, None, "rules: no static support without it")
    current = ctx.phase()
    rest = current.without(e)
    rng = np.random.default_rng(_draw_seed(ctx.state, spin))
    perturbations = [rng.normal(0.0, PERTURBATION_RAD, ch.model.nq - 7) for _ in range(PERTURBATIONS)]
    tries, stage, detail = [], 3, ""
    for seed_name, q_seed in _seeds(ctx, e, current, rest, perturbations):
        ok, q_goal, why = turn._posture_in(
            ctx, q_seed, rest, lift=e, max_iter=EXHAUSTIVE_ITERATIONS, give_up_early=False
        )
        if not ok:
            tries.append((None, seed_name, why))
            detail = detail or why
            continue
        move = _motion(ctx, [current, rest], q_goal, e)
        tries.append((None, seed_name, "moved" if move.ok else move.reason))
        if move.ok:
            return ExhaustiveResult(True, None, None, tuple(tries))
        stage, detail = 4, move.reason
    return ExhaustiveResult(False, None, f"{STAGES[stage]}: {detail}", tuple(tries))


# ---------------------------------------------------------------------------
# shared pieces


def _motion(ctx, phases, q_goal, e):
    """The game's motion stage with every remedy (a fresh first try: no key)."""
    timing = dict.fromkeys(turn.TIMING_KEYS, 0.0)
    return turn._move(
        ctx, phases, np.asarray(ctx.player["q"], float), q_goal, e, timing, key=None, retries=True
    )


def _seeds(ctx, e, current, target, perturbations):
    """(name, q) of the posture seeds, all deterministic: the current posture (the game's
    seed); the same with the moving limb at its reference joints (a limb folded by
    earlier moves starts unfolded); the reference posture over the new stance (the base
    moved by the shift of the contacts' centroid, the heading kept); the current posture
    with small joint perturbations (drawn from a generator seeded by the draw)."""
    ch = ctx.character
    model = ch.model
    q_now = np.asarray(ctx.player["q"], float)
    yield "current", q_now
    yield "limb at reference", turn.limb_at_reference(ch, q_now, e)
    q = ch.q_ref.copy()
    shift = _centroid(target) - _centroid(current)
    q[:2] = q_now[:2] + shift[:2]
    Rz = pin.utils.rpyToMatrix(0.0, 0.0, ctx.heading)
    q[3:7] = pin.Quaternion(Rz @ pin.Quaternion(ch.q_ref[3:7]).toRotationMatrix()).coeffs()
    yield "reference over the stance", q
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    for k, dq in enumerate(perturbations):
        q = q_now.copy()
        q[7:] = np.clip(q_now[7:] + dq, lo, hi)
        yield f"perturbed {k + 1}", q


def _centroid(phase) -> np.ndarray:
    return np.mean([c.translation for c in phase.contacts], axis=0)


def _draw_seed(state: dict, spin: dict) -> int:
    """A seed for the perturbations that depends on the draw only (game seed, turn,
    effector, colour or lift): the same draw is searched the same way every time."""
    key = json.dumps(
        [state.get("seed"), state.get("turn"), spin["effector"], spin.get("colour"), spin["action"]]
    )
    return zlib.crc32(key.encode())
