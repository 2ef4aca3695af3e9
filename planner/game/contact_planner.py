"""One-step contact planner (paper section 7.1, case 1): where does the effector go?

Given the player's current contacts and a drawn (effector, colour), `rank_candidates` orders
the free dots of that colour: first those through which a quasi-static move can exist --
the next phase's support region and its kinematic polytope intersect, and so do the support
region of the swing phase (the effector lifted) and that kinematic polytope, where 2PAC
puts the second transition point -- then by the distance the effector travels.  Each test
is a 4-variable LP (the depth of the deepest point of the intersection), a few
microseconds through planner.solvers.  The turn (planner.game.turn) then asks the whole-body IK for a
posture with every contact held, the COM at a static point of the next phase, joint limits,
and no collision with the mat, itself or the other player; the caller takes the first
candidate that works.

Placements: a contact is on a dot when its contact points lie in the dot's disc; the
planner puts it at the point of the dot nearest the effector's home (see rank_candidates).
Surface contacts lie
flat: feet with the yaw they have in the reference posture relative to the heading, other
surface effectors (hands) turned toward the dot from the base, with their reference yaw
offset (so a hand lands as it would reaching straight out); point contacts take
Rz(heading), the convention of planner.centroidal.kinematics.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.centroidal.contacts import Contact, Phase, point_contact, surface_contact
from planner.centroidal.equilibrium import support_region
from planner.centroidal.kinematics import heading_of, heading_rotation, phase_polytope
from planner.centroidal.polytopes import Polytope
from planner.characters import load_character
from planner.game.settings import (
    BEYOND_MIN_DEPTH,
    DEPTH_CAP,
    DEPTH_TOL,
    DOT_MARGIN,
    FACING_MIN_DISTANCE,
    POINT_FOOT_RADIUS,
    RANK_DIGITS,
    REACH_SLACK,
    SHALLOW_MARGIN_SHARE,
    TARGET_COM_MARGINS,
    ZERO_ROW_NORM,
)
from planner.solvers import INF, solve_lp, solve_qp


@dataclass(frozen=True)
class Candidate:
    dot: str
    position: np.ndarray  # dot centre (world)
    yaw: float  # yaw of the contact frame
    distance: float  # effector travel in the plane (m)
    depth: float  # reachability LP depth (m); < 0: no quasi-static move through it
    reason: str | None  # None for a candidate to try, else why it is excluded
    # tried although the LPs see no static COM within the sampled kinematic polytopes:
    # the character's TOML leaves reach to the whole-body IK (see beyond_polytopes)
    beyond: bool = False


def contact_at(character, effector: str, position, yaw: float, heading: float) -> Contact:
    """The contact at `position` on the mat: a surface's frame origin, or a point foot's
    contact point (a foot sphere's lowest point; its centre goes r above, see Contact)."""
    spec = character.effector(effector)
    p = np.asarray(position, float)
    if spec.is_surface:
        return surface_contact(
            effector, heading_rotation(yaw), p, spec.half_size[0], spec.half_size[1], spec.friction
        )
    return point_contact(effector, heading_rotation(heading), p, spec.friction)


def phase_of(character, placements: dict, heading: float) -> Phase:
    """The phase of a player's placements {effector: {"position", "yaw"}} (table order)."""
    return Phase(
        tuple(
            contact_at(character, e, placements[e]["position"], placements[e]["yaw"], heading)
            for e in character.effector_names
            if e in placements
        )
    )


@functools.cache
def reference_yaw(character_name: str, effector: str) -> float:
    """Yaw of the effector's contact frame relative to the base in the reference posture
    (Talos's right-hand frame faces backwards: its yaw offset is about pi)."""
    ch = load_character(character_name)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    return heading_of(data.oMf[ch.effector(effector).frame_id].rotation) - heading_of(data.oMi[1].rotation)


def contact_yaw(character, effector: str, dot_position, base_xy, heading: float) -> float:
    """Feet keep the heading; other surface effectors (hands) face the direction from the
    base to the dot, with the frame's reference offset."""
    spec = character.effector(effector)
    offset = reference_yaw(character.name, effector) if spec.is_surface else 0.0
    if spec.is_surface and effector not in character.reference_contacts:
        d = np.asarray(dot_position, float)[:2] - np.asarray(base_xy, float)[:2]
        if np.linalg.norm(d) > FACING_MIN_DISTANCE:
            return _wrap(math.atan2(d[1], d[0]) + offset)
    return _wrap(heading + offset)


def _wrap(a: float) -> float:
    return float(math.atan2(math.sin(a), math.cos(a)))


def _row_norms(A: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(A, axis=1)
    return np.where(n > ZERO_ROW_NORM, n, 1.0)


def _offsets(h) -> np.ndarray:
    """Right-hand side of an H-representation: Region.a or Polytope.b."""
    return h.a if hasattr(h, "a") else h.b


def intersection_depth(region, polytope: Polytope, cap: float = DEPTH_CAP) -> tuple[float, np.ndarray | None]:
    """Largest t such that a point lies t deep (Euclidean, per facet) in both sets.

    `region` is a support Region (a vertical prism) or a Polytope.  Returns (t, point);
    t < 0 means the sets do not meet (t is then minus the overlap missing, up to the cap).
    """
    A = np.vstack([region.A, polytope.A])
    b = np.concatenate([_offsets(region), polytope.b])
    C = np.hstack([A, _row_norms(A)[:, None]])
    lb = np.array([-INF, -INF, -INF, -cap])
    ub = np.array([INF, INF, INF, cap])
    r = solve_lp(np.array([0.0, 0.0, 0.0, -1.0]), C=C, u=b, lb=lb, ub=ub)
    if not r.ok:
        return -math.inf, None
    return float(r.x[3]), r.x[:3].copy()  # type: ignore[index]  # r.ok: x is set


def play_radius(character, effector: str, dot_radius: float) -> float:
    """How far from the dot centre the contact frame may sit with the contact on the dot
    (for any yaw: the surface's half diagonal is what must fit)."""
    spec = character.effector(effector)
    half = math.hypot(*spec.half_size) if spec.is_surface else POINT_FOOT_RADIUS
    return max(dot_radius - half - DOT_MARGIN, 0.0)


@functools.cache
def _reference_offset(character_name: str, effector: str) -> tuple[float, float]:
    ch = load_character(character_name)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    base = data.oMi[1]
    local = base.rotation.T @ (data.oMf[ch.effector(effector).frame_id].translation - base.translation)
    return float(local[0]), float(local[1])


def home_position(character, effector: str, base_xy, heading: float) -> np.ndarray:
    """Where the effector is in the reference posture, for the current base (xy)."""
    ox, oy = _reference_offset(character.name, effector)
    c, s = math.cos(heading), math.sin(heading)
    return np.asarray(base_xy, float)[:2] + np.array([c * ox - s * oy, s * ox + c * oy])


def placement_on_dot(centre, radius: float, preferred_xy) -> np.ndarray:
    """The point of the disc (centre, radius) nearest the preferred position (z = 0)."""
    c = np.asarray(centre, float)
    d = np.asarray(preferred_xy, float)[:2] - c[:2]
    n = float(np.linalg.norm(d))
    xy = c[:2] + (d if n <= radius else d * (radius / n))
    return np.array([xy[0], xy[1], 0.0])


def rank_candidates(
    character,
    placements: dict,
    heading: float,
    base_xy,
    effector: str,
    dots: list[dict],
    excluded: dict[str, str],
    effector_position,
    dot_radius: float = 0.0,
) -> list[Candidate]:
    """Dots of the drawn colour, tryable ones first, then the excluded ones with their
    reasons (`excluded` maps dot id -> reason: occupied, blocked).

    On each dot the contact goes to the point nearest the effector's home position (its
    place in the reference posture, for the current base), within the play the dot
    leaves it.  Tryable dots are those passing the reachability LPs, ordered by distance:
    the effector's travel plus the distance from its home, so that a limb prefers short
    moves that keep the stance natural.
    """

    mass = character.mass
    current = phase_of(character, placements, heading)
    swing = current.without(effector) if effector in current.effectors else current
    swing_region = support_region(swing, mass) if len(swing) else None
    start = np.asarray(effector_position, float)
    home = home_position(character, effector, base_xy, heading)
    play = play_radius(character, effector, dot_radius)
    out = []
    for d in dots:
        pos = placement_on_dot(d["position"], play, home)
        dist = float(np.linalg.norm(pos[:2] - start[:2]) + np.linalg.norm(pos[:2] - home))
        yaw = contact_yaw(character, effector, pos, base_xy, heading)
        if d["id"] in excluded:
            out.append(Candidate(d["id"], pos, yaw, dist, -math.inf, excluded[d["id"]]))
            continue
        nxt = swing.with_contact(contact_at(character, effector, pos, yaw, heading))
        region = support_region(nxt, mass)
        depth, reason = _reachability(character, nxt, region, swing_region, d["id"])
        beyond = reason is not None and _beyond_polytopes(
            character, effector, pos, region, swing, swing_region
        )
        out.append(Candidate(d["id"], pos, yaw, dist, depth, None if beyond else reason, beyond))
    tryable = sorted(
        (c for c in out if c.reason is None and not c.beyond),
        key=lambda c: (round(c.distance, RANK_DIGITS), -c.depth, c.dot),
    )
    # the LPs' nearest misses first: the shallowest gap between the polytopes and the regions
    wider = sorted((c for c in out if c.beyond), key=lambda c: (-round(c.depth, RANK_DIGITS), c.dot))
    rest = [c for c in out if c.reason is not None]
    return tryable + wider + rest


def _reachability(character, nxt: Phase, region, swing_region, dot: str) -> tuple[float, str | None]:
    """(depth, reason or None) of the two reachability LPs of a placement: a static COM of
    the next phase (support region `region`) within reach of its contacts, and one on the
    other contacts alone."""
    K = phase_polytope(character.name, nxt)
    depth, _ = intersection_depth(region, K)
    if depth < DEPTH_TOL:
        return depth, "no static COM within reach of every contact"
    if swing_region is None:
        return depth, "no contact left to stand on while the effector moves"
    d2, _ = intersection_depth(swing_region, K)
    if d2 < DEPTH_TOL:
        return min(depth, d2), f"no static COM on the other contacts within reach of {dot}"
    return min(depth, d2), None


def beyond_polytopes(character) -> bool:
    """Whether the character's TOML ([planning] beyond_polytopes) has the game try dots that
    the sampled kinematic polytopes reject, as long as a static COM exists and the limbs'
    lengths allow: for point feet the polytopes are sampled with the base level (the COM in
    the base's axes), while real postures tilt the base toward the new foot."""
    return bool(character.config.get("planning", {}).get("beyond_polytopes", False))


def _beyond_polytopes(character, effector: str, pos, region, swing: Phase, swing_region) -> bool:
    """A placement the LPs reject that the game still tries (see beyond_polytopes): static
    regions (`region` with the effector, `swing_region` without) BEYOND_MIN_DEPTH deep,
    within the limbs' reach."""
    if not beyond_polytopes(character) or swing_region is None:
        return False
    for r in (region, swing_region):
        if r.empty or intersection_depth(r, WHOLE_SPACE)[0] < BEYOND_MIN_DEPTH:
            return False
    return out_of_reach(character, effector, swing, pos, 0.0) is None


# A polytope holding every COM of the game: the static region alone decides.
WHOLE_SPACE = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.full(6, 100.0))


def limb_reach(ch, effector: str) -> float:
    """An upper bound on the distance from the base (the root joint) to the effector's
    frame in any configuration: the lengths of the links of its chain, summed."""
    model = ch.model
    frame = model.frames[ch.effector(effector).frame_id]
    total = float(np.linalg.norm(frame.placement.translation))
    j = frame.parentJoint
    while j > 1:
        total += float(np.linalg.norm(model.jointPlacements[j].translation))
        j = model.parents[j]
    return total


def out_of_reach(ch, e, stance: Phase, dot_position, dot_radius) -> str | None:
    """Why no posture can put `e` on the dot while the stance holds, by the limb-length
    bound (sound: any posture must keep the base within reach of both limbs), or None."""
    reach_e = limb_reach(ch, e)
    centre = np.asarray(dot_position, float)
    for c in stance.contacts:
        gap = float(np.linalg.norm(centre[:2] - c.translation[:2])) - dot_radius
        bound = reach_e + limb_reach(ch, c.effector) + REACH_SLACK
        if gap > bound:
            return f"out of reach of {c.effector} ({gap:.2f} m away, limbs reach {bound:.2f} m)"
    return None


def target_com_region(phase: Phase, polytope: Polytope, mass: float, hold: Phase | None = None):
    """The COM region of a target posture: com_region on the stance `hold` alone first (a free
    limb that lands), then on the phase itself; None when neither has one."""
    for h in (hold, None) if hold is not None else (None,):
        region = com_region(phase, polytope, mass, hold=h)
        if region is not None:
            return region
    return None


def static_com_target(phase: Phase, polytope: Polytope, mass: float, near) -> np.ndarray | None:
    """COM nearest to `near` inside the support region and the kinematic polytope, kept
    TARGET_COM_MARGINS inside both when possible; None when they do not meet."""

    region = support_region(phase, mass)
    if region.empty:
        return None
    A = np.vstack([region.A, polytope.A])
    b = np.concatenate([region.a, polytope.b])
    norms = _row_norms(A)
    near = np.asarray(near, float)
    for m in TARGET_COM_MARGINS:
        r = solve_qp(2.0 * np.eye(3), -2.0 * near, C=A, u=b - m * norms)
        if r.ok:
            return r.x.copy()  # type: ignore[union-attr]  # r.ok: x is set
    return None


def com_region(
    phase: Phase,
    polytope: Polytope,
    mass: float,
    depth: float | None = None,
    margin: float = TARGET_COM_MARGINS[0],
    hold: Phase | None = None,
) -> Polytope | None:
    """Static COMs within reach, kept `margin` (m) inside the support region and the
    kinematic polytope -- or half the intersection's depth when it is shallower.

    Handed to the IK as a COM region rather than a point: the COM height is then the
    posture's choice (a wide stance or a hand on the mat lowers it), not a guess.
    `hold`: a second phase (the contacts the body stands on while the effector moves) whose
    support region the COM must lie in too: a target posture balanced on the stance alone
    is reached by a quasi-static move whose COM never leaves that stance, where a COM
    leaning onto the new contact asks the whole body for a shift that the kinematic
    polytopes (an approximation) may wrongly allow.
    Returns None when the intersection is empty.
    """

    region = support_region(phase, mass)
    if region.empty:
        return None
    RA, Ra = region.A, region.a
    if hold is not None:
        extra = support_region(hold, mass)
        if extra.empty:
            return None
        RA, Ra = np.vstack([RA, extra.A]), np.concatenate([Ra, extra.a])
        region = Polytope(RA, Ra)  # type: ignore[assignment]  # intersection_depth takes either
        depth = None
    if depth is None:
        depth, _ = intersection_depth(region, polytope)
    if depth < DEPTH_TOL:
        return None
    m = min(margin, max(depth, 0.0) * SHALLOW_MARGIN_SHARE)
    A = np.vstack([RA, polytope.A])
    norms = _row_norms(A)
    b = np.concatenate([Ra, polytope.b]) / norms - m
    return Polytope(A / norms[:, None], b)
