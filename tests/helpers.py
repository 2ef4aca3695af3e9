"""Helpers shared by the whole-body tests (test_ik.py, test_motion.py): the mat, and forward
kinematics and coal distances computed in the test, independently of the planner's own."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from planner.centroidal.kinematics import effector_contact
from planner.characters import load_character
from planner.wholebody import motion
from planner.wholebody.collision import CollisionScene, mat_obstacle
from planner.wholebody.ik import Kinematics
from planner.wholebody.settings import IKSettings

MAT = mat_obstacle(2.0, 2.0, 0.02)


def com_of(ch, q):
    return pin.centerOfMass(ch.model, ch.model.createData(), q).copy()


def world_bodies(ch, q):
    """(name, coal geometry, world placement) of every collision body of `ch` at `q`."""
    data = ch.model.createData()
    gdata = pin.GeometryData(ch.collision_model)
    pin.updateGeometryPlacements(ch.model, data, ch.collision_model, gdata, q)
    return [(go.name, go.geometry, pin.SE3(gdata.oMg[i]))
            for i, go in enumerate(ch.collision_model.geometryObjects)]


def dist(g1, M1, g2, M2):
    """Signed coal distance between two placed geometries."""
    return coal.distance(g1, M1, g2, M2, coal.DistanceRequest(), coal.DistanceResult())


def standing_frames(name: str, n: int, dt: float):
    """(character, scene, kin, settings, frames context) of `n` frames, `dt` apart, of a
    character standing still at its reference posture on the mat, every reference contact
    held (what planner.wholebody.motion's passes take)."""
    ch = load_character(name)
    scene = CollisionScene(name, [MAT], None)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    contacts = [(ch.effector(e), effector_contact(ch, e, data)) for e in ch.reference_contacts]
    columns = motion._limb_columns(ch)
    holds = [motion._hold(sp, c, columns) for sp, c in contacts]
    exempt = scene.exempt_mask(sorted(ch.reference_contacts))
    active = tuple(sorted(ch.reference_contacts))
    frames = motion._FrameContext(np.arange(n) * dt, [holds] * n, [contacts] * n, [exempt] * n,
                                  [active] * n, [], motion._soles(scene))
    return ch, scene, Kinematics(scene), IKSettings.for_character(ch), frames


def inside_triangle(p, tri) -> float:
    """Least signed distance (m) of the point p to the edges of triangle tri, inward > 0."""
    out = np.inf
    for k in range(3):
        a, b, c = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
        edge = b - a
        normal = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        if normal @ (c - a) < 0.0:
            normal = -normal
        out = min(out, float(normal @ (p - a)))
    return out


def first_try(state_file, spin: dict, dot=None):
    """The game's first pass (turn.attempt without its deferred remedies) at a stored state,
    for the player to move there."""
    from planner.game import turn

    st = json.loads(Path(state_file).read_text())
    ctx = turn.TurnContext.build(copy.deepcopy(st), st["to_move"])
    return turn.attempt(ctx, dict(spin), dot, retries=False)


def _nearest_driven(ch, joint):
    """The body's rigid group once the joints outside the effector chains are locked."""
    driven = set()
    for spec in ch.effectors.values():
        j = ch.model.frames[spec.frame_id].parentJoint
        while j > 0:
            driven.add(j)
            j = ch.model.parents[j]
    while joint > 0 and joint not in driven:
        joint = ch.model.parents[joint]
    return joint


def brute_self(ch, q):
    bodies = world_bodies(ch, q)
    gm = ch.collision_model
    out = {}
    for p in gm.collisionPairs:
        ga, gb = gm.geometryObjects[p.first], gm.geometryObjects[p.second]
        if _nearest_driven(ch, ga.parentJoint) == _nearest_driven(ch, gb.parentJoint):
            continue    # no driven joint between them: a constant distance
        (na, a, Ma), (nb, b, Mb) = bodies[p.first], bodies[p.second]
        out[(na, nb)] = dist(a, Ma, b, Mb)
    return out
