"""Bench section `exhaustive`: which draws are possible at all, and how many of those the
game's planner answers (issue 10).

It replays the first MAX_GAMES of the bench's seeded Talos-HyQ games (planner.bench.game;
default options), keeps every draw with the state it was drawn in, and asks the offline
exhaustive planner (planner.game.exhaustive) about the draws the game failed; a draw the game
played is solvable by definition and is counted, not searched again.  To stay bounded the
sample is deterministic: the draws of the first SAMPLED_TURNS turns of each game (the
first turns of a game do not depend on its turn cap, so only those are replayed).

Figures:
- spins.solvable (%): sampled draws the exhaustive planner (or the game) solves;
- spins.solved_of_solvable (%): solvable sampled draws the game solved (target >= 97);
- spins.impossible: the unsolvable draws, counted by the furthest stage the search
  reached and its reason, numbers left out (`reasons`);
- spins.planner_misses: the draws the exhaustive planner solved and the game did not
  (`misses`: seed, turn, character, effector, colour, the dot found, the game's reason,
  and `remedies_skipped` for a draw whose motion the game would have remedied only had
  every draw of the turn failed: a later draw was played instead).

SAMPLED_TURNS = 10 (123 draws, 63 of them searched) took 31 minutes on a 2-core machine
running the slow tests beside it (22 minutes for 119 draws on an earlier commit, with one
other process): about 15-20 minutes idle.  Most of it goes to Talos draws whose postures exist
but whose motions all
fail, each motion tried with every remedy (up to 3 minutes for one draw); seeds 0, 4 and
5 take under a minute each, seed 3 ten.  Not run by default: `twister bench exhaustive`.
"""

from __future__ import annotations

import copy
import re
import time
from collections import Counter
from typing import Any

from planner.bench import figure
from planner.game import engine as game, exhaustive

PLAYERS = ("talos", "hyq")
SAMPLED_TURNS = 10
# the first six of the bench's games: each searched draw may take minutes
MAX_GAMES = 6


def sampled_draws(seeds=range(MAX_GAMES), turns: int = SAMPLED_TURNS, players=PLAYERS):
    """Every draw of the first `turns` turns of each seeded game, in play order, as dicts
    (seed, turn, character, draw, result, state): `state` is the state it was drawn in."""
    for seed in seeds:
        state = game.new_game(list(players), seed)
        for _ in range(turns):
            if state["status"] != "playing":
                break
            before = copy.deepcopy(state)
            state, record = game.play_turn(state)
            attempts = record["attempts"]
            for i, a in enumerate(attempts):
                draw = {k: a[k] for k in ("effector", "colour", "action", "explicit")}
                yield {
                    "seed": seed,
                    "turn": before["turn"],
                    "character": record["character"],
                    "draw": draw,
                    "result": a["result"],
                    "state": before,
                    "remedies_skipped": _remedies_skipped(attempts, i),
                }


def _remedies_skipped(attempts: list, i: int) -> bool:
    """Whether draw i failed on a motion the game would remedy only in its second pass
    (game.play_turn: Two passes) and a later draw was played in the first pass, so the
    remedies were never tried on it."""
    moved = [k for k, a in enumerate(attempts) if a["result"] == "moved"]
    tracking = (attempts[i]["result"] or "").startswith(("COM tracking", "COM height tracking"))
    return tracking and bool(moved) and moved[0] > i and moved[0] == len(attempts) - 1


def judge(draws):
    """Each draw with `solvable`, `game_solved` and the exhaustive result (None for a draw
    the game played)."""
    for d in draws:
        solved = d["result"] == "moved"
        res = None if solved else exhaustive.solve_exhaustively(d["state"], d["draw"])
        yield dict(d, game_solved=solved, solvable=solved or res.solvable, exhaustive=res)


def _group(reason: str) -> str:
    """An unsolvable draw's reason without its dot and numbers, so that alike ones count
    together: 'no posture: left_foot cannot reach its contact'.  (Not game.plain_reason:
    its words are for players, and its key "mat" also matches "kinematic".)"""
    stage, _, detail = reason.partition(": ")
    if stage == "out of reach":
        return stage
    detail = re.sub(r"^[a-z]+-\d+: ", "", detail)  # the dot
    detail = detail.split(", held back by")[0]  # which bodies touched
    detail = re.sub(r"\s*\([^)]*\)", "", detail)  # (28.3 mm off), (t = 1.2 s)
    detail = re.sub(r"\b\d+(\.\d+)?\b", "#", detail)
    return f"{stage}: {detail}"


def figures(judged: list, seconds: float, turns: int = SAMPLED_TURNS):
    n = len(judged)
    solvable = [d for d in judged if d["solvable"]]
    solved = [d for d in solvable if d["game_solved"]]
    searched = sum(d["exhaustive"] is not None for d in judged)
    sample: dict[str, Any] = {
        "draws": n,
        "searched": searched,
        "turns_per_game": turns,
        "seconds": round(seconds, 1),
    }
    yield figure(
        "spins.solvable",
        round(100.0 * len(solvable) / n, 1) if n else float("nan"),
        "%",
        target="report",
        solvable=len(solvable),
        **sample,
    )
    yield figure(
        "spins.solved_of_solvable",
        round(100.0 * len(solved) / len(solvable), 1) if solvable else float("nan"),
        "%",
        target=">= 97",
        solved=len(solved),
        solvable=len(solvable),
        **sample,
    )
    impossible = [d for d in judged if not d["solvable"]]
    reasons = Counter(_group(d["exhaustive"].reason) for d in impossible)
    yield figure("spins.impossible", len(impossible), "draws", reasons=dict(reasons.most_common()), **sample)
    misses = [
        {
            "seed": d["seed"],
            "turn": d["turn"],
            "character": d["character"],
            "effector": d["draw"]["effector"],
            "colour": d["draw"]["colour"],
            "action": d["draw"]["action"],
            "dot": d["exhaustive"].dot,
            "game_reason": d["result"],
            "remedies_skipped": d["remedies_skipped"],
        }
        for d in solvable
        if not d["game_solved"]
    ]
    yield figure("spins.planner_misses", len(misses), "draws", misses=misses, **sample)


def run(seeds=range(MAX_GAMES), turns: int = SAMPLED_TURNS):
    t0 = time.perf_counter()
    judged = list(judge(sampled_draws(seeds, turns)))
    yield from figures(judged, time.perf_counter() - t0, turns)
