"""A swinging limb whose path enters the mat's touch zone far from the limb is brought in
over frames, not in one (IKSettings.touch_step): the stored state of a draw the game
rejected for a COM jump at that frame is played, and its motion checked independently."""
from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.bench.physics import check_move
from planner.characters import load_character
from planner.game import turn
from planner.wholebody.settings import IKSettings

# Talos to move at seed 1, turn 28 (the state the game had there, stored): its left hand to
# yellow. With the touch task's full error, the hand's path reaches the touch zone 5 cm
# from the hand, the task's weight steps up 100-fold and the whole body is yanked after it:
# the COM jumps 2.4 cm off its curve in one frame.
STATE = Path(__file__).parent / "data" / "talos_touch_zone.json"
SPIN = {"effector": "left_hand", "colour": "yellow", "action": "place", "explicit": False}


def _played(monkeypatch=None, touch_step=None):
    if touch_step is not None:
        original = IKSettings.for_character.__func__

        def patched(cls, character):
            return dataclasses.replace(original(cls, character), touch_step=touch_step)

        monkeypatch.setattr(IKSettings, "for_character", classmethod(patched))
    st = json.loads(STATE.read_text())
    ctx = turn.TurnContext.build(copy.deepcopy(st), st["to_move"])
    return turn.attempt(ctx, dict(SPIN), None, retries=False)


def test_a_hand_entering_the_touch_zone_far_from_its_path_keeps_the_com_on_its_curve():
    assert IKSettings.for_character(load_character("talos")).touch_step < 0.05
    res = _played()
    assert res.ok, res.reason
    rec = res.record
    m = rec["motion"]
    c = check_move(rec, "talos")   # pinocchio's COM of the recorded q, scipy's force LP
    assert c.valid.all()
    ch = load_character("talos")
    data = ch.model.createData()
    coms = np.array([pin.centerOfMass(ch.model, data, np.asarray(q, float)) for q in m["q"]])
    step = np.linalg.norm(np.diff(coms, axis=0), axis=1) / np.diff(m["times"])
    assert step.max() < 0.5   # m/s: no frame throws the COM (rejected: 2.3 cm in one 40 ms frame)


def test_the_same_draw_with_the_touch_task_unclamped_loses_its_com(monkeypatch):
    res = _played(monkeypatch, touch_step=math.inf)
    assert not res.ok and res.reason.startswith("COM tracking error")
