"""Helpers shared by the whole-body tests (test_ik.py, test_motion.py): the mat, and forward
kinematics and coal distances computed in the test, independently of the planner's own."""
from __future__ import annotations

import coal
import pinocchio as pin

from planner.collision import mat_obstacle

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
