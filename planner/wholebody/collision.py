"""Distances between a character, static obstacles and another character (coal via Pinocchio).

A `CollisionScene` gathers what one character may hit during a turn: its own bodies (the
SRDF-filtered self pairs of `Character.collision_model`, convex hulls), static obstacles (the
mat) and, optionally, the other character frozen in a given posture. It precomputes bounding
volumes once (a sphere per moving body, a world AABB per fixed body), so that each query runs
a cheap numpy broad phase and calls coal only for pairs whose lower bound is under the margin.

Queries return `Proximity` records with witness points and a unit normal, which is what the
inverse kinematics needs to linearise a distance:

    d(q + dq) ~ d + n' (J_a(p_a) - J_b(p_b)) dq,

with `n` pointing from body b to body a (moving a along +n increases d).

Conventions: signed distances (negative = penetration depth, from coal's EPA on convex
hulls); obstacles with `support=True` (the mat) may be touched by the bodies of effectors in
contact (`EffectorSpec.bodies`), passed per query as `exempt`; nothing may touch the other
character.

Scenes are immutable once built and may be shared across threads; the mutable Pinocchio
data lives in a `Workspace` that each caller creates with `scene.workspace()`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from planner.characters import Character, load_character
from planner.wholebody.settings import (
    CAPSULE_PADDING,
    MINIMUM_SLACK,
    OTHER_BODIES_CACHE,
    ROUND_OFF,
    SPHERE_PASS,
    TINY,
)

SELF, OBSTACLE, OTHER = "self", "obstacle", "other"
KINDS = (SELF, OBSTACLE, OTHER)


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A static body of the scene. `support` obstacles may be touched at contacts."""

    name: str
    geometry: coal.CollisionGeometry
    placement: pin.SE3
    support: bool = True


def mat_obstacle(
    half_x: float, half_y: float, thickness: float, center_xy=(0.0, 0.0), name: str = "mat"
) -> Obstacle:
    """A thin box whose top face is the plane z = 0, centred on `center_xy`."""
    for field_name, v in (("half_x", half_x), ("half_y", half_y), ("thickness", thickness)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"mat_obstacle: {field_name} must be a positive number, got {v!r}")
    cx, cy = (float(v) for v in center_xy)
    box = coal.Box(2.0 * half_x, 2.0 * half_y, float(thickness))
    return Obstacle(name, box, pin.SE3(np.eye(3), np.array([cx, cy, -0.5 * thickness])), True)


@dataclass(slots=True)
class Proximity:
    """A near pair: body `body` of the character against `other_body`.

    `joint` / `other_joint` are parent joints in the character's model (`other_joint` is -1
    for fixed bodies: obstacles and the other character). `normal` points from the other
    body to `body`; `distance` is signed.
    """

    kind: str
    body: str
    geom: int
    joint: int
    point: np.ndarray
    other_body: str
    other_geom: int
    other_joint: int
    other_point: np.ndarray
    normal: np.ndarray
    distance: float


@dataclass
class QueryResult:
    """Near pairs under the margin, and the exact minimum distance of each kind.

    `minimum[kind]` is the smallest signed distance over all pairs of that kind (inf when
    the scene has none); `closest[kind]` the Proximity that realises it.
    """

    near: list[Proximity]  # pairs under their margin (see `reach`)
    minimum: dict[str, float]
    closest: dict[str, Proximity | None]
    # per kind: whether minimum[kind] is exact or only a lower bound (see query's `bounded`)
    exact: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(KINDS, True))


@dataclass(eq=False)
class Workspace:
    """Per-caller mutable state: Pinocchio data of the character, body poses, coal buffers."""

    data: pin.Data
    body_poses: np.ndarray | None = None  # (n, 4, 4) world placements of the bodies
    request: coal.DistanceRequest = field(default_factory=coal.DistanceRequest)
    result: coal.DistanceResult = field(default_factory=coal.DistanceResult)
    # Temporal coherence of successive queries (see CollisionScene.query): body poses at the
    # previous query and, per pair, a lower bound on its current distance.
    poses: np.ndarray | None = None
    centres: np.ndarray | None = None  # (n, 3) capsule centres at the previous query
    relative: tuple | None = None  # their centres and rotations in the root's frame
    # Pinocchio's geometry data, once the workspace is used for more than one query: self
    # distances then run in one C++ call each, on placements updated with the body poses.
    geometry_data: pin.GeometryData | None = None
    geometry_poses: np.ndarray | None = None  # the body poses geometry_data was updated for
    updates: int = 0
    bounds: dict = field(default_factory=dict)

    def coherence(self) -> Coherence | None:
        """What the last query left for the next one (None before any)."""
        if self.poses is None or self.centres is None:
            return None
        return Coherence(self.poses, self.centres, self.relative, dict(self.bounds))

    def resume(self, state: Coherence) -> None:
        """The next query starts from `state`'s poses and bounds, as if it had come right
        after the query that left it: where that query was made at a configuration nearer
        the next one than the workspace's last (a polishing pass's frame and the tracked
        frame it came from), its bounds leave fewer pairs in doubt."""
        self.poses, self.centres, self.relative = state.poses, state.centres, state.relative
        self.bounds = dict(state.bounds)


@dataclass(frozen=True, eq=False)
class Coherence:
    """A query's body poses and per-pair lower bounds (see Workspace.coherence); its arrays
    are never written to, so that it stays valid for the poses it holds."""

    poses: np.ndarray
    centres: np.ndarray
    relative: tuple | None
    bounds: dict


def _local_capsule(geometry) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule (segment a-b, radius r) containing the body, in the geometry frame.

    Links are long and thin, so capsules give much tighter lower bounds than spheres: at
    Talos's standing posture they cut the narrow-phase calls of a query several times.
    """
    if isinstance(geometry, coal.Sphere):
        return np.zeros(3), np.zeros(3), float(geometry.radius)
    if isinstance(geometry, coal.Cylinder):
        h = float(geometry.halfLength)
        return np.array([0, 0, -h]), np.array([0, 0, h]), float(geometry.radius)
    if isinstance(geometry, coal.ConvexBase):
        pts = np.array(geometry.points(), float).reshape(-1, 3)
    else:
        if geometry.aabb_radius < 0:
            geometry.computeLocalAABB()
        lo, hi = np.array(geometry.aabb_local.min_), np.array(geometry.aabb_local.max_)
        pts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    mid = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mid, full_matrices=False)
    axis = vt[0]
    s = (pts - mid) @ axis
    perp = np.linalg.norm((pts - mid) - np.outer(s, axis), axis=1)
    # every point projects inside [s.min, s.max], so its distance to the segment is `perp`
    return mid + s.min() * axis, mid + s.max() * axis, float(perp.max()) + CAPSULE_PADDING


def segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Distances between segments [p1, q1] and [p2, q2], row-wise (n, 3) arrays (Ericson).

    Few array operations (it runs on every query, over a few tens of pairs, where each
    operation costs more than its arithmetic)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    G = np.einsum("anx,bnx->abn", (d1, d2, r), (d1, d2), optimize=False)  # all dot products
    a, b, c = G[0, 0], G[0, 1], G[2, 0]
    e, f = G[1, 1], G[2, 1]
    eps = TINY
    a_ok, e_ok = a > eps, e > eps
    a_safe, e_safe = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    # parallel segments (denom ~ 0): s = 0, then t and s clamped below
    denom = np.where(denom > eps * np.maximum(a * e, eps), denom, np.inf)
    s = ((b * f - c * e) / denom).clip(0.0, 1.0)
    t = (b * s + f) / e_safe
    # t outside [0, 1]: clamp it and recompute s for the clamped t
    out = (t < 0.0) | (t > 1.0)
    s = np.where(out, ((np.where(t > 1.0, b, 0.0) - c) / a_safe).clip(0.0, 1.0), s)
    t = t.clip(0.0, 1.0)
    # degenerate segments (points): the first is a point (s = 0, t = f / e clamped), the
    # second is a point (t = 0, s = -c / a clamped)
    s = np.where(a_ok, np.where(e_ok, s, (-c / a_safe).clip(0.0, 1.0)), 0.0)
    t = np.where(e_ok, np.where(a_ok, t, (f / e_safe).clip(0.0, 1.0)), 0.0)
    w = r + s[:, None] * d1 - t[:, None] * d2
    return np.sqrt(np.einsum("ij,ij->i", w, w))


def _box_gap(lo1, hi1, lo2, hi2) -> np.ndarray:
    """Distance between axis-aligned boxes (broadcasting)."""
    gap = np.maximum(np.maximum(lo2 - hi1, lo1 - hi2), 0.0)
    return np.sqrt((gap * gap).sum(axis=-1))


def _world_aabb(geometry, placement: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    if geometry.aabb_radius < 0:
        geometry.computeLocalAABB()
    lo, hi = np.array(geometry.aabb_local.min_), np.array(geometry.aabb_local.max_)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    world = corners @ placement.rotation.T + placement.translation
    return world.min(axis=0), world.max(axis=0)


@dataclass(frozen=True, eq=False)
class _Fixed:
    names: tuple[str, ...]
    geometries: tuple
    placements: tuple[pin.SE3, ...]
    lo: np.ndarray  # (k, 3) world AABBs
    hi: np.ndarray
    support: np.ndarray  # (k,) bool: contacts may rest on it
    # the other character's bodies: their capsules in the world (ends (k, 3), radii (k,)),
    # much tighter bounds than the AABBs where many frames are searched (least_distance)
    capsules: tuple | None = None


def _fixed_set(items) -> _Fixed:
    names, geoms, places, los, his, sup = [], [], [], [], [], []
    for name, geom, placement, support in items:
        lo, hi = _world_aabb(geom, placement)
        names.append(name)
        geoms.append(geom)
        places.append(placement)
        los.append(lo)
        his.append(hi)
        sup.append(bool(support))
    k = len(names)
    return _Fixed(
        tuple(names),
        tuple(geoms),
        tuple(places),
        np.array(los).reshape(k, 3),
        np.array(his).reshape(k, 3),
        np.array(sup, bool),
    )


@functools.lru_cache(maxsize=OTHER_BODIES_CACHE)
def _other_bodies(name: str, q_bytes: bytes) -> _Fixed:
    ch = load_character(name)
    bodies = character_bodies(name)
    q = np.frombuffer(q_bytes, dtype=float)
    data = ch.model.createData()
    pin.forwardKinematics(ch.model, data, q)
    T = bodies.poses(data)
    fixed = _fixed_set(
        (f"{name}/{bodies.names[i]}", bodies.geometries[i], pin.SE3(T[i, :3, :3], T[i, :3, 3]), False)
        for i in range(len(bodies.names))
    )
    E = T[:, :3, :] @ bodies.cap_h
    return dataclasses.replace(fixed, capsules=(E[:, :, 0], E[:, :, 1], bodies.cap_r))


def other_character_bodies(name: str, q) -> _Fixed:
    ch = load_character(name)
    q = np.asarray(q, float).ravel()
    if q.shape != (ch.model.nq,) or not np.all(np.isfinite(q)):
        raise ValueError(f"other: q must be {ch.model.nq} finite numbers for {name!r}, got shape {q.shape}")
    return _other_bodies(name, q.tobytes())


def driven_joints(character: Character) -> frozenset[int]:
    """Joints the inverse kinematics moves: every ancestor of an effector's contact frame.

    Joints beyond the effectors (grippers) and off the limbs (the head) stay as they are.
    """
    model = character.model
    driven = set()
    for spec in character.effectors.values():
        j = model.frames[spec.frame_id].parentJoint
        while j > 0:
            driven.add(j)
            j = model.parents[j]
    return frozenset(driven)


@dataclass(frozen=True, eq=False)
class CharacterBodies:
    """What collision queries need of a character, computed once per process."""

    names: tuple[str, ...]
    geometries: tuple
    parent_joints: np.ndarray  # (n,)
    local: np.ndarray  # (n, 4, 4) placement of each body in its parent joint
    cap_a: np.ndarray  # (n, 3) capsule segment ends and radius, body frame
    cap_b: np.ndarray
    cap_r: np.ndarray
    pairs: np.ndarray  # (P, 2) self pairs that the IK can change
    pair_ids: np.ndarray  # (P,) their indices in the collision model's pairs
    driven: frozenset[int]
    points: tuple  # per body: its vertices (k, 3) if it has flat faces, else None
    # cap_h and rho: always given by character_bodies below; None only as the dataclass default
    # (n, 4, 3) capsule ends and centre, homogeneous columns
    cap_h: np.ndarray = None  # type: ignore[assignment]
    # (n,) bounding-sphere radii about the capsule centres
    rho: np.ndarray = None  # type: ignore[assignment]

    def poses(self, data: pin.Data) -> np.ndarray:
        """World placements (n, 4, 4) of the bodies from the joint placements in data."""
        # tolist hands out the placements in one call (iterating the vector converts each)
        joints = np.array([M.homogeneous for M in data.oMi.tolist()])
        return joints[self.parent_joints] @ self.local


@functools.cache
def character_bodies(name: str) -> CharacterBodies:
    ch = load_character(name)
    gm = ch.collision_model
    objs = list(gm.geometryObjects)
    parents = np.array([go.parentJoint for go in objs], int)
    caps = [_local_capsule(go.geometry) for go in objs]
    driven = driven_joints(ch)
    chains = {}
    for j in set(parents.tolist()):
        c, k = set(), int(j)
        while k > 0:
            c.add(k)
            k = int(ch.model.parents[k])
        chains[j] = c
    ids = [
        i
        for i, p in enumerate(gm.collisionPairs)
        if (chains[int(parents[p.first])] ^ chains[int(parents[p.second])]) & driven
    ]
    pairs = [(gm.collisionPairs[i].first, gm.collisionPairs[i].second) for i in ids]
    return CharacterBodies(
        names=tuple(go.name for go in objs),
        geometries=tuple(go.geometry for go in objs),
        parent_joints=parents,
        local=np.array([go.placement.homogeneous for go in objs]).reshape(-1, 4, 4),
        cap_a=np.array([c[0] for c in caps]).reshape(-1, 3),
        cap_b=np.array([c[1] for c in caps]).reshape(-1, 3),
        cap_r=np.array([c[2] for c in caps]),
        pairs=np.array(pairs, int).reshape(-1, 2),
        pair_ids=np.array(ids, int),
        driven=driven,
        points=tuple(_vertices(go.geometry) for go in objs),
        cap_h=np.array(
            [np.vstack([np.column_stack([c[0], c[1], 0.5 * (c[0] + c[1])]), np.ones(3)]) for c in caps]
        ).reshape(-1, 4, 3),
        rho=np.array([0.5 * np.linalg.norm(c[1] - c[0]) + c[2] for c in caps]),
    )


def _vertices(geometry):
    if isinstance(geometry, coal.ConvexBase):
        return np.array(geometry.points(), float).reshape(-1, 3)
    if isinstance(geometry, coal.Box):
        h = np.array(geometry.halfSide, float)
        return np.array([[x, y, z] for x in (-h[0], h[0]) for y in (-h[1], h[1]) for z in (-h[2], h[2])])
    return None


def _witness(g1, M1, g2, M2, request, res):
    """(signed distance, witness point on 1, on 2, unit normal from 2 to 1) with coal."""
    res.clear()
    d = coal.distance(g1, M1, g2, M2, request, res)
    p1, p2 = res.getNearestPoint1(), res.getNearestPoint2()
    return d, p1, p2, _unit_normal(-res.normal, p1, p2)  # coal's normal goes from 1 to 2


def _unit_normal(nrm, p1, p2):
    length = math.sqrt(nrm.dot(nrm))
    if not length > 0.5:  # also catches NaN
        diff = p1 - p2
        nd = math.sqrt(diff.dot(diff))
        return diff / nd if nd > TINY else np.array([0.0, 0.0, 1.0])
    if abs(length - 1.0) > ROUND_OFF:
        return nrm / length
    return nrm


class CollisionScene:
    """One character against itself, static obstacles and (optionally) another character.

    `other` is None or a pair (character name, q). Cheap to build (the character's bodies
    and the other character's placements are cached). Self pairs whose relative placement
    only depends on joints the inverse kinematics never moves (see `driven_joints`) are left
    out: their distance is fixed.
    """

    def __init__(self, character_name: str, obstacles=(), other=None):
        self.character: Character = load_character(character_name)
        ch = self.character
        self.model = ch.model
        bodies = character_bodies(character_name)
        self.bodies = bodies
        self.names = bodies.names
        self.geometries = bodies.geometries
        self.parent_joints = bodies.parent_joints
        self.cap_a, self.cap_b, self.cap_r = bodies.cap_a, bodies.cap_b, bodies.cap_r
        self.driven = bodies.driven
        self.pairs = bodies.pairs
        self.obstacles = tuple(obstacles)
        for ob in self.obstacles:
            if not isinstance(ob, Obstacle):
                raise TypeError(f"obstacles: expected Obstacle, got {type(ob).__name__}")
        self.fixed_obstacles = _fixed_set(
            (o.name, o.geometry, o.placement, o.support) for o in self.obstacles
        )
        if other is None:
            self.other_name = None
            self.other_q = None
            self.fixed_other = _fixed_set(())
        else:
            try:
                oname, oq = other
            except (TypeError, ValueError):
                raise ValueError("other: expected (character name, q) or None") from None
            self.other_name = oname
            self.other_q = np.asarray(oq, float).copy()
            self.fixed_other = other_character_bodies(oname, oq)
        self.geom_index = {n: i for i, n in enumerate(self.names)}
        # The root: bodies carried by the free-flyer joint (joint 1).
        self.root_geoms = np.flatnonzero(self.parent_joints == 1)
        # the body whose frame relative motions are measured in (see query)
        self._ref = int(self.root_geoms[0]) if self.root_geoms.size else None
        self._first = np.ascontiguousarray(self.pairs[:, 0])
        self._second = np.ascontiguousarray(self.pairs[:, 1])
        self._all_pairs = np.arange(len(self.pairs))
        self._pair_lists = (self._first.tolist(), self._second.tolist())
        # per pair: sums of the bodies' sphere and capsule radii
        self._pair_rho = bodies.rho[self._first] + bodies.rho[self._second]
        self._pair_r = self.cap_r[self._first] + self.cap_r[self._second]
        self._rho_r = bodies.rho - self.cap_r  # per body: its sphere beyond its capsule
        self._pair_id_list = bodies.pair_ids.tolist()
        self._parents_list = self.parent_joints.tolist()
        self._margin_cache: dict = {}
        n = len(self.names)
        self._grids = {
            kind: (np.repeat(np.arange(n), len(f.names)), np.tile(np.arange(len(f.names)), n))
            for kind, f in ((OBSTACLE, self.fixed_obstacles), (OTHER, self.fixed_other))
        }

    # ---------------------------------------------------------------- workspace
    def workspace(self) -> Workspace:
        return Workspace(self.model.createData())

    def local_points(self, i: int) -> np.ndarray | None:
        """Vertices of body i in its own frame (convex hulls and boxes), None otherwise."""
        return self.bodies.points[i]

    def body_indices(self, names) -> np.ndarray:
        idx = []
        for n in names:
            if n not in self.geom_index:
                raise KeyError(f"{self.character.name} has no collision body {n!r}")
            idx.append(self.geom_index[n])
        return np.array(idx, int)

    def exempt_mask(self, effectors) -> np.ndarray:
        """Bodies allowed to touch support obstacles when `effectors` are in contact."""
        mask = np.zeros(len(self.names), bool)
        for e in effectors:
            spec = self.character.effector(e)
            mask[self.body_indices(spec.bodies)] = True
        return mask

    # ---------------------------------------------------------------- queries
    def update(self, ws: Workspace, q=None) -> None:
        """Geometry placements for q (or for the kinematics already in ws.data)."""
        if q is not None:
            pin.forwardKinematics(self.model, ws.data, q)
        ws.body_poses = self.bodies.poses(ws.data)
        ws.updates += 1
        if ws.geometry_data is None and ws.updates >= 2 and len(self.pairs):
            # worth its ~1 ms of allocation only for a workspace that keeps being used
            ws.geometry_data = pin.GeometryData(self.character.collision_model)
        if ws.geometry_data is not None:
            pin.updateGeometryPlacements(
                self.model, ws.data, self.character.collision_model, ws.geometry_data
            )
            ws.geometry_poses = ws.body_poses

    def query(
        self,
        ws: Workspace,
        margin: float,
        exempt=None,
        kinds=KINDS,
        minimum: bool = True,
        geoms=None,
        shift=None,
        reach=None,
        bounded=(),
    ) -> QueryResult:
        """Near pairs (signed distance < margin) and per-kind minimum distances.

        Call `update` first. `exempt` is a boolean mask of bodies allowed on support
        obstacles (see `exempt_mask`). `geoms` restricts the character's bodies considered
        (e.g. the root); `shift` translates every body by a world vector (used to test
        where the root would be if the COM were tracked). When `minimum` is set, pairs are
        evaluated in increasing order of their lower bound until it passes the best
        distance, which gives the exact minimum per kind at the cost of a few extra calls.
        `reach` (per body, m) widens the margin of every pair by how far its bodies may move
        before the next query, so that fast bodies are caught before they cross it.
        Kinds in `bounded` skip the extra calls of `minimum`: their minimum is then a lower
        bound (the least of the pairs evaluated and of the others' bounds), exact whenever a
        pair is under the margin, and `exact[kind]` says which it is. A check against a
        threshold under the margin needs no more; where the figure itself is recorded, it is
        made exact afterwards for the few configurations that may hold it.
        """
        if ws.body_poses is None:
            raise RuntimeError("CollisionScene.query: call update(ws, q) first")
        T = ws.body_poses.copy()
        coherent = shift is None
        if not coherent:
            T[:, :3, 3] += np.asarray(shift, float)
        # capsule ends and centres in the world, one product for all bodies
        E = T[:, :3, :] @ self.bodies.cap_h
        pa, pb = E[:, :, 0], E[:, :, 1]
        at = _Placed(
            _LazySE3(T),
            pa,
            pb,
            E[:, :, 2],
            None if geoms is None else np.isin(np.arange(len(self.names)), geoms),
            np.minimum(pa, pb),
            np.maximum(pa, pb),
        )
        moved, moved_rel = self._moved_since(ws, T, at.mid) if coherent else (None, None)
        found = _Found(minimum, frozenset(bounded) if minimum else frozenset())
        slack = MINIMUM_SLACK if minimum else 0.0
        if SELF in kinds and len(self.pairs):
            self._query_self(ws, found, at, margin, reach, moved, moved_rel, coherent, slack)
        exempt = np.zeros(len(self.names), bool) if exempt is None else np.asarray(exempt, bool)
        for kind, fixed in ((OBSTACLE, self.fixed_obstacles), (OTHER, self.fixed_other)):
            if kind in kinds and fixed.names:
                self._query_fixed(ws, found, at, kind, fixed, margin, reach, moved, exempt, coherent, slack)
        if moved is not None and len(kinds) < len(KINDS) and bool(np.any(moved > 0.0)):
            # the bounds of a kind left out are of the poses before: no longer any
            for kind in KINDS:
                if kind not in kinds:
                    ws.bounds.pop(kind, None)
        return QueryResult(found.near, found.mins, found.closest, found.exact)

    def _moved_since(self, ws: Workspace, T, mid):
        """(per body, an upper bound on how far its points moved since the workspace's last
        query, inf without one; the same in the root body's frame, or None), the workspace
        then holding these poses.

        Distance is 1-Lipschitz in each body's displacement: a pair's distance at the last
        query, minus how far each body has moved since, bounds its distance now. Within a
        motion or a Newton loop this prunes most pairs that the capsules cannot.
        (A body's points move by at most its centre's travel plus rho times the rotation's
        spectral norm, |R1 - R0| = sqrt(3 - trace(R0' R1)).)
        Self distances do not change when both bodies move rigidly together, so for self
        pairs the motion in the root body's frame bounds them too, and much more tightly
        while the whole body sways (arms against the trunk, thighs against each other)."""
        rho = self.bodies.rho
        relative = self._in_root_frame(T, mid)
        moved_rel = None
        if ws.poses is None or ws.poses.shape != T.shape or ws.centres is None:
            moved = np.full(len(self.names), np.inf)
            ws.bounds = {}
        else:
            moved = _travel(mid, T[:, :3, :3], ws.centres, ws.poses[:, :3, :3], rho)
            if relative is not None and ws.relative is not None:
                moved_rel = _travel(relative[0], relative[1], ws.relative[0], ws.relative[1], rho)
        ws.poses = T
        ws.centres = mid.copy()
        ws.relative = relative
        return moved, moved_rel

    def _in_root_frame(self, T, mid) -> tuple | None:
        """(capsule centres, rotations) of the bodies at poses T (centres `mid`) in the root
        body's frame, or None for a character without one."""
        if self._ref is None:
            return None
        Rr, tr = T[self._ref, :3, :3], T[self._ref, :3, 3]
        return (mid - tr) @ Rr, Rr.T @ T[:, :3, :3]

    def _query_self(
        self, ws, found: _Found, at: _Placed, margin, reach, moved, moved_rel, coherent: bool, slack: float
    ) -> None:
        a, b = self._first, self._second
        pair_margin = self._margins(margin) if reach is None else margin + reach[a] + reach[b]
        bound = ws.bounds.get(SELF) if coherent else None
        if bound is None:
            lower = np.full(len(a), -np.inf)
        elif moved_rel is None:
            lower = bound - moved[a] - moved[b]
        else:
            lower = bound - np.minimum(moved[a] + moved[b], moved_rel[a] + moved_rel[b])
        # Cheap bounds first: the previous distance minus the motion since; then, for
        # the pairs it leaves in doubt only, the bounding spheres and the capsules.
        doubt = np.flatnonzero(lower < pair_margin + slack)
        if doubt.size > SPHERE_PASS:
            # many pairs (a first query): spheres first, capsules for those they keep
            da, db = a[doubt], b[doubt]
            dm = at.mid[da] - at.mid[db]
            sph = np.sqrt(np.einsum("ij,ij->i", dm, dm)) - self._pair_rho[doubt]
            lower[doubt] = np.maximum(lower[doubt], sph)
            doubt = doubt[lower[doubt] < pair_margin[doubt] + slack]
        if doubt.size:
            # capsules (tighter than the spheres, which contain them)
            da, db = a[doubt], b[doubt]
            lower[doubt] = np.maximum(
                lower[doubt],
                segment_distances(at.pa[da], at.pb[da], at.pa[db], at.pb[db]) - self._pair_r[doubt],
            )
        if coherent:
            # kept for the next query; evaluated pairs overwrite theirs with the exact
            # distance in `consider`
            bound = lower
            ws.bounds[SELF] = bound
        candidates = self._all_pairs if at.active is None else np.flatnonzero(at.active[a] | at.active[b])
        found.consider(
            SELF, lower, candidates, self._self_evaluator(ws, at.placements, coherent), bound, pair_margin
        )

    def _self_evaluator(self, ws, placements, coherent: bool):
        """Proximity of self pair j, by coal on the query's placements or, when the
        workspace's geometry data holds them, in one C++ call each."""
        first_, second_ = self._pair_lists
        names, geometries, parents = self.names, self.geometries, self._parents_list
        if coherent and ws.geometry_data is not None and ws.geometry_poses is ws.body_poses:
            gm, gd, ids = self.character.collision_model, ws.geometry_data, self._pair_id_list

            def evaluate(j):  # runs some ten times per query: kept inline
                i, k = first_[j], second_[j]
                res = pin.computeDistance(gm, gd, ids[j])
                pi, pk = res.getNearestPoint1(), res.getNearestPoint2()
                return Proximity(
                    SELF,
                    names[i],
                    i,
                    parents[i],
                    pi,
                    names[k],
                    k,
                    parents[k],
                    pk,
                    _unit_normal(-res.normal, pi, pk),
                    res.min_distance,
                )

            return evaluate
        request, result = ws.request, ws.result

        def evaluate_coal(j):
            i, k = first_[j], second_[j]
            d, pi, pk, nrm = _witness(
                geometries[i], placements[i], geometries[k], placements[k], request, result
            )
            return Proximity(SELF, names[i], i, parents[i], pi, names[k], k, parents[k], pk, nrm, d)

        return evaluate_coal

    def _query_fixed(
        self,
        ws,
        found: _Found,
        at: _Placed,
        kind,
        fixed: _Fixed,
        margin,
        reach,
        moved,
        exempt,
        coherent: bool,
        slack: float,
    ) -> None:
        k = len(fixed.names)
        bi, fi = self._grid(kind, k)  # body and fixed body of each entry
        bound = ws.bounds.get(kind) if coherent else None
        if kind in found.bounded and not fixed.support.any():
            # the other character out of every pair's reach: a box around every body against
            # each of its bodies' boxes
            r = self.cap_r[:, None]
            lo, hi = (at.lo - r).min(0), (at.hi + r).max(0)
            gap = float(_box_gap(lo, hi, fixed.lo, fixed.hi).min())
            if gap >= margin + (0.0 if reach is None else float(reach.max())):
                if coherent:
                    ws.bounds[kind] = (
                        np.full(len(bi), gap) if bound is None else np.maximum(bound - moved[bi], gap)
                    )
                found.bound_only(kind, gap)
                return
        r = self.cap_r
        pair_margin = self._margins(margin, kind) if reach is None else margin + reach[bi]
        lower = np.full(len(bi), -np.inf) if bound is None else bound - moved[bi]
        doubt = np.flatnonzero(lower < pair_margin + slack)
        if doubt.size:
            # capsule vs AABB: the larger of two lower bounds, the capsule's own AABB
            # and its bounding sphere
            # (one fixed body, the mat: its box for every entry, not gathered per entry)
            db = bi[doubt] if k > 1 else doubt
            flo, fhi = (fixed.lo[fi[doubt]], fixed.hi[fi[doubt]]) if k > 1 else (fixed.lo[0], fixed.hi[0])
            box = _box_gap(at.lo[db], at.hi[db], flo, fhi)
            c = at.mid[db]
            off = np.minimum(np.maximum(c, flo), fhi) - c
            sph = np.sqrt(np.einsum("ij,ij->i", off, off)) - self._rho_r[db]
            lower[doubt] = np.maximum(lower[doubt], np.maximum(box, sph) - r[db])
        if coherent:
            bound = lower
            ws.bounds[kind] = bound
        allowed = ~(exempt[bi] & fixed.support[fi])
        if at.active is not None:
            allowed &= at.active[bi]
        found.consider(
            kind,
            lower,
            np.flatnonzero(allowed),
            lambda j: self._fixed_pair(ws, at.placements, j // k, fixed, j % k, kind),
            bound,
            pair_margin,
        )

    def lowered_bounds(self, state: Coherence, poses: np.ndarray, exempt) -> dict | None:
        """Per kind, a lower bound on its least distance at body poses `poses` (bodies in
        `exempt` may touch support obstacles), from what a query at `state` left: each pair's
        bound less how far its bodies moved since (in the root body's frame too, for self
        pairs). No query: a nearby frame's pairs, each by its own motion, bound much more
        tightly than its least distance less the largest motion. None when the state holds
        no bounds of a kind."""
        world = body_displacements(self, state.poses, poses)
        out = {SELF: np.inf}
        if len(self.pairs):
            bound = state.bounds.get(SELF)
            if bound is None:
                return None
            a, b = self._first, self._second
            moved = world[a] + world[b]
            relative = self._in_root_frame(poses, (poses[:, :3, :] @ self.bodies.cap_h[:, :, 2:])[:, :, 0])
            if relative is not None and state.relative is not None:
                c0, R0 = state.relative
                root = _travel(relative[0], relative[1], c0, R0, self.bodies.rho)
                moved = np.minimum(moved, root[a] + root[b])
            out[SELF] = float((bound - moved).min())
        for kind, fixed in ((OBSTACLE, self.fixed_obstacles), (OTHER, self.fixed_other)):
            out[kind] = np.inf
            if not fixed.names:
                continue
            bound = state.bounds.get(kind)
            if bound is None:
                return None
            bi, fi = self._grid(kind, len(fixed.names))
            allowed = ~(np.asarray(exempt, bool)[bi] & fixed.support[fi])
            if allowed.any():
                out[kind] = float((bound - world[bi])[allowed].min())
        return out

    def least_distance(self, kind: str, poses, exempts, best: float = np.inf):
        """(least distance, frame, Proximity) between the character and the fixed bodies of
        `kind` (OBSTACLE or OTHER) over frames of body poses `poses` (F, n, 4, 4), each with
        its mask of bodies exempt on support obstacles; (best, -1, None) when none is under
        `best`. One search over every frame's pairs at once, in increasing order of their
        lower bounds until one passes the least distance found: a motion's clearance costs
        a few distance calls, not a query per frame. The bounds hold for pairs apart; a
        pair that overlaps has a bound <= 0 but may be deeper: every such pair is evaluated.
        """
        fixed = self.fixed_obstacles if kind == OBSTACLE else self.fixed_other
        if len(poses) == 0 or len(fixed.names) == 0:
            return best, -1, None
        P = np.asarray(poses)[:, :, :3, :] @ self.bodies.cap_h  # (F, n, 3, 3): ends, centre
        exempts = np.asarray(exempts, bool)
        # (frame, body) first: each body's sphere against the box around every fixed body
        # it may not touch
        blocked = exempts if fixed.support.all() else np.zeros_like(exempts)
        mid = P[..., 2]
        coarse = (
            np.linalg.norm(np.clip(mid, fixed.lo.min(0), fixed.hi.max(0)) - mid, axis=-1) - self.bodies.rho
        )
        coarse = np.where(blocked, np.inf, coarse).reshape(-1)
        order = np.argsort(coarse)
        arg, at = None, -1
        ws = Workspace(self.model.createData())
        # the nearest body first, so that `best` prunes the others
        for entries in (order[:1], order[1:]):
            entries = entries[(coarse[entries] < best) | (coarse[entries] <= 0.0)]
            if not entries.size:
                continue
            f, i = np.divmod(entries, P.shape[1])
            lower = self._fixed_bounds(P[f, i], i, fixed, exempts[f, i], best)
            e, j = np.nonzero((lower < best) | (lower <= 0.0))
            best, found = self._search(lower[e, j], f[e], i[e], j, poses, mid, fixed, kind, best, ws)
            if found is not None:
                arg, at = found
        return best, at, arg

    def _search(self, lower, frames, bodies, others, poses, mid, fixed: _Fixed, kind, best: float, ws):
        """(best, (Proximity, frame) or None) over candidate pairs (bound, frame, body,
        fixed body), pair by pair in increasing order of their least bound. A motion's
        frames are close to one another: a pair's exact distance at one frame, less how far
        its body moved since, bounds it at every other frame (distance is 1-Lipschitz while
        positive), which leaves most frames of a pair unevaluated."""
        found = None
        if lower.size == 0:
            return best, found
        key = bodies * len(fixed.names) + others
        groups = np.split(np.argsort(key, kind="stable"), np.flatnonzero(np.diff(np.sort(key))) + 1)
        rho = self.bodies.rho
        for least, g in sorted(((float(lower[g].min()), g) for g in groups), key=lambda x: x[0]):
            if least >= best and least > 0.0:
                break
            L, F = lower[g].copy(), frames[g]
            i, j = int(bodies[g[0]]), int(others[g[0]])
            R = np.array([poses[f][i, :3, :3] for f in F])
            while True:
                m = int(np.argmin(L))
                if L[m] >= best and L[m] > 0.0:
                    break
                f = int(F[m])
                T = poses[f]
                p = self._fixed_pair(ws, {i: coal.Transform3s(T[i, :3, :3], T[i, :3, 3])}, i, fixed, j, kind)
                if p.distance < best:
                    best, found = p.distance, (p, f)
                L[m] = np.inf
                moved = np.linalg.norm(mid[F, i] - mid[f, i], axis=1) + rho[i] * np.sqrt(
                    np.maximum(0.0, 3.0 - np.einsum("gab,ab->g", R, R[m]))
                )
                reach = p.distance - moved
                L = np.where(reach > 0.0, np.maximum(L, reach), L)
        return best, found

    def _fixed_bounds(self, P, bodies, fixed: _Fixed, exempt, best: float) -> np.ndarray:
        """Lower bounds (m, k) on the distances of m placed bodies (P: (m, 3, 3) capsule
        ends and centre, `bodies` their indices) to each fixed body: capsules against
        the other character's capsules, else against the fixed bodies' boxes."""
        pa, pb, mid = P[:, :, 0], P[:, :, 1], P[:, :, 2]
        r, rho = self.cap_r[bodies][:, None], self.bodies.rho[bodies][:, None]
        if fixed.capsules is None:
            lo, hi = np.minimum(pa, pb)[:, None], np.maximum(pa, pb)[:, None]
            off = np.clip(mid[:, None], fixed.lo, fixed.hi) - mid[:, None]
            lower = (
                np.maximum(_box_gap(lo, hi, fixed.lo, fixed.hi), np.linalg.norm(off, axis=-1) - (rho - r)) - r
            )
        else:
            fa, fb, fr = fixed.capsules
            fmid, frho = 0.5 * (fa + fb), 0.5 * np.linalg.norm(fb - fa, axis=1) + fr
            lower = np.linalg.norm(mid[:, None] - fmid, axis=-1) - rho - frho
            e, j = np.nonzero((lower < best) | (lower <= 0.0))
            if e.size:
                caps = segment_distances(pa[e], pb[e], fa[j], fb[j]) - r[e, 0] - fr[j]
                lower[e, j] = np.maximum(lower[e, j], caps)
        return np.where(exempt[:, None] & fixed.support[None, :], np.inf, lower)

    def _margins(self, margin: float, kind: str = SELF) -> np.ndarray:
        """The same margin for every pair of a kind (read-only: callers index it, never
        write). Filled lazily; two threads racing here store equal arrays."""
        key = (kind, float(margin))
        m = self._margin_cache.get(key)
        if m is None:
            size = len(self.pairs) if kind == SELF else self._grids[kind][0].size
            m = np.full(size, float(margin))
            m.flags.writeable = False
            self._margin_cache[key] = m
        return m

    def _grid(self, kind, k):
        """(body, fixed body) index of each entry of the n x k pairs against a fixed set."""
        return self._grids[kind]

    def _distance(self, ws, g1, M1, g2, M2):
        return _witness(g1, M1, g2, M2, ws.request, ws.result)

    def _fixed_pair(self, ws, placements, a, fixed: _Fixed, k, kind) -> Proximity:
        d, pa, pb, n = self._distance(
            ws, self.geometries[a], placements[a], fixed.geometries[k], fixed.placements[k]
        )
        return Proximity(
            kind, self.names[a], int(a), self._parents_list[a], pa, fixed.names[k], int(k), -1, pb, n, d
        )


def body_displacements(scene: CollisionScene, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Upper bound (per body, m) on how far any point of each body moved between two sets
    of body poses (n, 4, 4): its capsule centre's travel plus its rotation times its radius."""
    centre = scene.bodies.cap_h[:, :, 2:]  # homogeneous capsule centres
    dc = ((after[:, :3, :] - before[:, :3, :]) @ centre)[:, :, 0]
    trace = np.einsum("gij,gij->g", before[:, :3, :3], after[:, :3, :3])
    return np.sqrt(np.einsum("ij,ij->i", dc, dc)) + scene.bodies.rho * np.sqrt(np.maximum(0.0, 3.0 - trace))


def _travel(c1, R1, c0, R0, rho) -> np.ndarray:
    """Per body, a bound on how far its points moved from centre c0 and rotation R0 to c1
    and R1 (radius rho about the centre): the centre's travel plus rho times the rotation's
    spectral norm, |R1 - R0| <= sqrt(3 - trace(R0' R1))."""
    dc = c1 - c0
    trace = np.einsum("gij,gij->g", R0, R1)
    return np.sqrt(np.einsum("ij,ij->i", dc, dc)) + rho * np.sqrt(np.maximum(0.0, 3.0 - trace))


class _LazySE3:
    """coal transforms of the body poses, built on first use (most bodies are never
    queried); coal takes them as they are, where a pin.SE3 would be converted per call."""

    def __init__(self, T):
        self.T = T
        self.cache = {}

    def __getitem__(self, i):
        M = self.cache.get(i)
        if M is None:
            M = self.cache[i] = coal.Transform3s(self.T[i, :3, :3], self.T[i, :3, 3])
        return M


@dataclass(frozen=True, eq=False)
class _Placed:
    """The character's bodies where a query looks at them."""

    placements: _LazySE3
    pa: np.ndarray  # (n, 3) capsule ends and centres, world
    pb: np.ndarray
    mid: np.ndarray
    active: np.ndarray | None  # bodies the query considers (None: all)
    lo: np.ndarray  # (n, 3) corners of the boxes around the capsules' segments
    hi: np.ndarray


class _Found:
    """What a query gathers: near pairs, and the minimum distance of each kind and the pair
    that realises it."""

    def __init__(self, minimum: bool, bounded=frozenset()):
        self.minimum = minimum
        self.bounded = bounded
        self.near: list[Proximity] = []
        self.mins = dict.fromkeys(KINDS, np.inf)
        self.closest: dict[str, Proximity | None] = dict.fromkeys(KINDS)
        self.exact = dict.fromkeys(KINDS, True)

    def bound_only(self, kind, lower: float) -> None:
        """No pair of a bounded kind is under its margin: its minimum is `lower` at least."""
        if lower < self.mins[kind]:
            self.mins[kind], self.closest[kind], self.exact[kind] = lower, None, False

    def consider(self, kind, lower, candidates, evaluate, bound, pair_margin) -> None:
        """Pairs whose lower bound is under their margin are evaluated (in increasing order of
        the bound); when the minimum is wanted, then the others whose bound is under the best
        distance found, in increasing order until it passes it. Near pairs are the first ones
        only (a pair's distance is above its bound). `bound` (or None) receives the exact
        distance of every pair evaluated."""
        if candidates.size == 0:
            return
        whole = candidates.size == lower.size  # every pair: no gathering
        lc = lower if whole else lower[candidates]
        must = lc < (pair_margin if whole else pair_margin[candidates])
        first = candidates[must]
        order = first  # index order: near pairs come out in an order of their own, not of the bounds
        best, arg = np.inf, None
        for j, pm in zip(order.tolist(), pair_margin[order].tolist()):
            p = evaluate(j)
            d = p.distance
            if bound is not None:
                bound[j] = d
            if d < best:
                best, arg = d, p
            if d < pm:
                self.near.append(p)
        if kind in self.bounded:
            rest = lc[~must]
            lowest = float(rest.min()) if rest.size else np.inf
            if lowest < best:
                best, arg = lowest, None
                self.exact[kind] = False
        elif self.minimum:
            # a bound <= 0 may belong to a pair deeper than it says (the capsules' and boxes'
            # gaps stop at 0): those are evaluated whatever the best
            keep = np.flatnonzero(((lc < best) | (lc <= 0.0)) & ~must)
            if keep.size:
                rest, lr = candidates[keep], lc[keep]
                idx = np.argsort(lr)
                for j, lb in zip(rest[idx].tolist(), lr[idx].tolist()):
                    if lb >= best and lb > 0.0:
                        break
                    p = evaluate(j)
                    if bound is not None:
                        bound[j] = p.distance
                    if p.distance < best:
                        best, arg = p.distance, p
        if best < self.mins[kind]:
            self.mins[kind], self.closest[kind] = best, arg


def joint_jacobian(model, data, joint, cache=None):
    """(J (6, nv) in LOCAL_WORLD_ALIGNED, joint origin) after computeJointJacobians; `cache`
    (a dict valid for one linearisation) shares them between pairs."""
    if cache is not None and joint in cache:
        return cache[joint]
    out = (
        pin.getJointJacobian(model, data, joint, pin.LOCAL_WORLD_ALIGNED),
        data.oMi[joint].translation.copy(),
    )
    if cache is not None:
        cache[joint] = out
    return out


def distance_jacobian(model: pin.Model, data: pin.Data, p: Proximity, cache=None) -> np.ndarray:
    """Row (nv,) with d(distance)/dq for a Proximity, first order.

    n' J_p = n' J_v + (r x n)' J_w for a point p = o + r on a joint with velocity (v, w).
    """
    n = p.normal
    J, origin = joint_jacobian(model, data, p.joint, cache)
    row = n @ J[:3] + cross3(p.point - origin, n) @ J[3:]
    if p.other_joint >= 0:
        J, origin = joint_jacobian(model, data, p.other_joint, cache)
        row = row - (n @ J[:3] + cross3(p.other_point - origin, n) @ J[3:])
    return row


def cross3(u, v):
    """u x v for 3-vectors (np.cross costs ~30 us of argument handling on them)."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])
