"""A foot moved to a dot whose first target posture leaves no COM curve in balance while the
foot is in the air is played from a target balanced on the three feet left standing
(turn._held_again): the stored state of a draw the game used to reject is played, and its
motion checked independently."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner.bench.physics import check_move
from planner.characters import load_character
from planner.game import turn
from tests.helpers import first_try, inside_triangle

# HyQ to move at seed 0, turn 25 (the state the game had there, stored): its left hind foot
# to red. The first target's COM leans onto the new foot, out of reach of the other three
# feet's support triangle as the kinematic polytopes see it: neither 2PAC nor the
# quasi-static detour has a balanced swing from it.
STATE = Path(__file__).parent / "data" / "hyq_swing_stance.json"
SPIN = {"effector": "lh_foot", "colour": "red", "action": "place", "explicit": False}


@pytest.fixture(autouse=True)
def _first_target_lags(monkeypatch):
    """The first target's move, without its lift-off posture (turn._through_lift_off), which
    answers this draw too, from the first target: what is pinned here is the second target's
    path alone, which the draws without a lift-off posture need."""
    monkeypatch.setattr(turn, "_lift_off_curve", lambda *args: None)


def _played():
    return first_try(STATE, SPIN)


def test_a_foot_with_no_balanced_swing_from_its_first_target_is_played_from_one_over_the_stance():
    res = _played()
    assert res.ok, res.reason
    rec = res.record
    assert check_move(rec, "hyq").valid.all()  # pinocchio's COM of the recorded q, scipy's LP
    ch = load_character("hyq")
    data = ch.model.createData()
    q_end = np.asarray(rec["motion"]["q"][-1], float)
    pin.framesForwardKinematics(ch.model, data, q_end)
    com = pin.centerOfMass(ch.model, data, q_end)
    stance = [e for e in ch.effector_names if e != SPIN["effector"]]
    tri = np.array([data.oMf[ch.effector(e).frame_id].translation[:2] for e in stance])
    # on flat ground the static region is the feet's convex hull: the end posture stands
    # on the three feet alone, the moved one only touching
    assert inside_triangle(com[:2], tri) > 0.005


def test_the_same_draw_without_the_second_target_has_no_balanced_swing(monkeypatch):
    monkeypatch.setattr(turn, "_held_again", lambda ctx, target, q_now, timing, retries, failed: failed)
    res = _played()
    assert not res.ok and res.reason.startswith(turn.UNBALANCED_SWING)
