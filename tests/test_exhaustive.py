"""The offline exhaustive planner (planner.game.exhaustive) against facts it does not decide:
draws the game itself played, the rules, and distances no limb can span."""
from __future__ import annotations

import copy
import functools

import numpy as np
import pinocchio as pin
import pytest

from planner.bench.exhaustive import sampled_draws
from planner.characters import load_character
from planner.game import contact_planner as cp, engine as game, exhaustive, mat as matlib


@functools.cache
def _draws(seed: int, turns: int) -> tuple:
    return tuple(sampled_draws([seed], turns))


def test_a_draw_the_game_played_is_solvable_and_the_search_replays():
    d = _draws(0, 3)[0]
    assert d["result"] == "moved"
    r = exhaustive.solve_exhaustively(d["state"], d["draw"])
    assert r.solvable and r.reason is None
    assert matlib.dot_table(d["state"]["mat"])[r.dot]["colour"] == d["draw"]["colour"]
    assert r.tries[-1][2] == "moved"
    # deterministic: the same draw is searched the same way
    assert exhaustive.solve_exhaustively(d["state"], d["draw"]) == r


def test_every_dot_taken_or_blocked_is_unsolvable_by_the_rules():
    # seed 0, turn 2 (Talos to move) on a mat left with only the blue dots that the players'
    # limbs hold or that HyQ stands over
    st = copy.deepcopy(_draws(0, 3)[2]["state"])
    occupied = game.occupied_dots(st)
    other = st["players"][1 - st["to_move"]]
    och = load_character(other["character"])
    blue = [x["id"] for x in matlib.dots_of_colour(st["mat"], "blue")]
    blocked = matlib.blocked_dots(st["mat"], blue, och.model, och.collision_model,
                                  np.asarray(other["q"]), st["options"]["block_height"])
    taken = {x for x in blue if x in occupied or x in blocked}
    assert taken   # the fact, from the rules
    st["mat"]["dots"] = [x for x in st["mat"]["dots"] if x["colour"] != "blue" or x["id"] in taken]
    spin = {"effector": "left_hand", "colour": "blue", "action": "place", "explicit": False}
    r = exhaustive.solve_exhaustively(st, spin)
    assert not r.solvable and r.dot is None
    assert r.reason.startswith("rules:")
    assert {t[0] for t in r.tries} == taken


def test_dots_beyond_any_limb_are_out_of_reach():
    st = game.new_game(["talos", "hyq"], 0)
    far = copy.deepcopy(st)
    for dot in far["mat"]["dots"]:
        if dot["colour"] == "red":
            dot["position"][0] += 8.0       # 8 m beyond the mat: no 1 m leg spans that
    spin = {"effector": "left_foot", "colour": "red", "action": "place", "explicit": False}
    r = exhaustive.solve_exhaustively(far, spin)
    assert not r.solvable
    assert r.reason.startswith("out of reach")
    assert len(r.tries) == len(matlib.dots_of_colour(far["mat"], "red"))


def test_limb_reach_bounds_the_reference_posture():
    # an upper bound: never below the base-to-effector distance of an actual posture
    for name in ("talos", "hyq"):
        ch = load_character(name)
        data = ch.model.createData()
        pin.framesForwardKinematics(ch.model, data, ch.q_ref)
        for e in ch.effector_names:
            actual = np.linalg.norm(data.oMf[ch.effector(e).frame_id].translation - data.oMi[1].translation)
            assert actual <= cp.limb_reach(ch, e) < 2.0


@pytest.mark.slow
def test_exhaustive_solves_every_draw_the_game_solved():
    """On the first turns of two seeded games, every draw the game played is solvable."""
    played = [d for seed in (0, 1) for d in _draws(seed, 8) if d["result"] == "moved"]
    assert len(played) >= 12
    missed = [(d["seed"], d["turn"], d["draw"]) for d in played
              if not exhaustive.solve_exhaustively(d["state"], d["draw"]).solvable]
    assert not missed


def test_bench_figures_count_draws_by_what_was_decided():
    from planner.bench.exhaustive import figures

    def judged(solved, solvable, reason=None, dot=None):
        res = None if solved else exhaustive.ExhaustiveResult(solvable, dot, reason)
        return {"seed": 0, "turn": 1, "character": "hyq", "draw": {"effector": "lf_foot", "colour": "red",
                "action": "place"}, "result": "moved" if solved else "x", "remedies_skipped": False,
                "game_solved": solved, "solvable": solvable, "exhaustive": res}

    sample = ([judged(True, True)] * 6 + [judged(False, True, dot="red-2")] * 2
              + [judged(False, False, "rules: every dot of the colour is taken or blocked")] * 1
              + [judged(False, False, "no posture: red-1: lf_foot cannot reach its contact (28.3 mm off)"),
                 judged(False, False, "no posture: red-4: lf_foot cannot reach its contact (5.0 mm off)")])
    f = {x["name"]: x for x in figures(sample, 1.0, 3)}
    assert f["spins.solvable"]["value"] == round(100 * 8 / 11, 1)
    assert f["spins.solved_of_solvable"]["value"] == 75.0
    assert f["spins.impossible"]["reasons"] == {"no posture: lf_foot cannot reach its contact": 2,
                                                "rules: every dot of the colour is taken or blocked": 1}
    assert [m["dot"] for m in f["spins.planner_misses"]["misses"]] == ["red-2", "red-2"]


def test_remedies_skipped_only_when_a_later_draw_was_played_in_the_first_pass():
    from planner.bench.exhaustive import _remedies_skipped

    tracking = {"result": "COM tracking error 1.2 cm (tracking stopped at 1.4 s of 3.6 s)"}
    other = {"result": "right_hand cannot reach its contact (64.2 mm off)"}
    moved = {"result": "moved"}
    assert _remedies_skipped([tracking, moved], 0)
    assert not _remedies_skipped([other, moved], 0)
    assert not _remedies_skipped([tracking, other], 0)          # the turn fell: remedied and failed
    assert not _remedies_skipped([moved, tracking], 1)          # second pass played draw 0
