"""A foot flying near the mat keeps its sole above it (ik.Floor): the collision rows against
the mat exempt a limb that close to it, as they do a contact, and a foot that could not keep
up with its swing was pressed millimetres into the mat to make up the distance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.bench.physics import check_move
from planner.wholebody import ik
from tests.helpers import first_try

# Talos to move at seed 0, turn 16 (the state the game had there, stored): its right foot to
# green-0, a stretch at the edge of the leg's reach; the game's own first pass without the
# floor rows rejected it: "a foot or hand sinks 2.6 mm into the mat".
STATE = Path(__file__).parent / "data" / "talos_touchdown_floor.json"
SPIN = {"effector": "right_foot", "colour": "green", "action": "place", "explicit": False}
DOT = "green-0"
LIMIT_MM = 2.0  # issue 9: no foot deeper than 2 mm in the mat on any frame


def _played():
    return first_try(STATE, SPIN, DOT)


def test_a_foot_stretching_to_its_dot_lands_without_sinking_into_the_mat():
    res = _played()
    assert res.ok, res.reason
    # the lowest point of every collision body of every frame (pinocchio's FK of the recorded
    # q, coal's convex vertices), and eq. (1) by scipy's force LP, independently of the IK
    check = check_move(res.record, "talos")
    assert 1000.0 * float(check.penetration.max()) <= LIMIT_MM
    assert check.valid.all()


def test_without_the_floor_rows_the_same_foot_sinks(monkeypatch):
    def no_rows(self, floor, damper):
        return np.zeros((0, self.n)), np.zeros(0)

    monkeypatch.setattr(ik.Kinematics, "floor_rows", no_rows)
    res = _played()
    assert not res.ok and "sinks" in res.reason
