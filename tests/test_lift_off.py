"""A lift-and-place whose body cannot follow its COM curve to the first transition point, or
that has no curve in balance while the limb is in the air, is planned through a lift-off
posture (turn._lift_off_curve): the stored states of two draws the game used to reject are
played, and their motions checked independently of the planner."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.bench.physics import check_move
from planner.characters import load_character
from planner.game import turn
from tests.helpers import first_try, inside_triangle

# HyQ to move at seed 1, turn 15 (the state the game had there, stored): its left front foot
# to blue. Its hip joints already at their limits, the body could not bring its COM to where
# the transition QP put the lift-off point (2 cm behind at 0.39 s): "COM tracking error".
STATE = Path(__file__).parent / "data" / "hyq_lift_off.json"
SPIN = {"effector": "lf_foot", "colour": "blue", "action": "place", "explicit": False}
# HyQ to move at seed 3, turn 19: its left front foot to green. The kinematic polytope of the
# four-foot stance met the three feet's static region nowhere: no transition point, no curve
# in balance while the foot is up, and the target over the three feet (_held_again) neither.
BALANCE_STATE = Path(__file__).parent / "data" / "hyq_lift_off_balance.json"
BALANCE_SPIN = {"effector": "lf_foot", "colour": "green", "action": "place", "explicit": False}
LIMIT_MM = 2.0  # issue 9: no foot deeper than 2 mm in the mat, lifted ones clear of it
AIRBORNE = 0.002  # m: a sphere whose lowest point is higher than this is off the mat


def _played(state=STATE, spin=SPIN):
    return first_try(state, spin)


def _check_played(res, effector: str) -> None:
    assert res.ok, res.reason
    rec = res.record
    check = check_move(rec, "hyq")  # pinocchio's COM of the recorded q, scipy's force LP
    assert check.valid.all()
    assert 1000.0 * float(check.penetration.max()) <= LIMIT_MM
    ch = load_character("hyq")
    data = ch.model.createData()
    moved = ch.effector(effector)
    stance = [ch.effector(e) for e in ch.effector_names if e != effector]
    airborne = 0
    for q in np.asarray(rec["motion"]["q"], float):
        pin.framesForwardKinematics(ch.model, data, q)
        if data.oMf[moved.frame_id].translation[2] - moved.sphere_radius <= AIRBORNE:
            continue
        airborne += 1
        tri = np.array([data.oMf[s.frame_id].translation[:2] for s in stance])
        # flat ground: while the foot is in the air the COM stands over the other three
        assert inside_triangle(pin.centerOfMass(ch.model, data, q)[:2], tri) > 0.0
    assert airborne > 10  # the foot did leave the mat


def test_a_foot_whose_body_lagged_its_curve_is_played_through_a_lift_off_posture():
    _check_played(_played(), SPIN["effector"])


def test_a_foot_with_no_balanced_swing_is_played_through_a_lift_off_posture():
    _check_played(_played(BALANCE_STATE, BALANCE_SPIN), BALANCE_SPIN["effector"])


def test_the_same_draw_without_the_lift_off_posture_lags_its_curve(monkeypatch):
    monkeypatch.setattr(turn, "_lift_off_curve", lambda *args: None)
    res = _played()
    assert not res.ok and res.reason.startswith("COM tracking")


def test_the_draw_without_a_balanced_swing_is_refused_without_the_lift_off_posture(monkeypatch):
    monkeypatch.setattr(turn, "_lift_off_curve", lambda *args: None)
    res = _played(BALANCE_STATE, BALANCE_SPIN)
    assert not res.ok and res.reason.startswith(turn.UNBALANCED_SWING)
