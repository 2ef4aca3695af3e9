"""Seeded games shared by the tests that read their move records (played once per run)."""
from __future__ import annotations

import functools

from planner.game import engine as game


@functools.cache
def seeded_records(players: tuple[str, str], seed: int, turns: int) -> tuple[dict, ...]:
    """Every turn's record of a seeded game, up to `turns` turns or the end of the game
    (a fall included). Shared between tests: read them, never change them."""
    state = game.new_game(list(players), seed)
    records = []
    for _ in range(turns):
        if state["status"] != "playing":
            break
        state, rec = game.play_turn(state)
        records.append(rec)
    return tuple(records)


def played_moves(players: tuple[str, str], seed: int, turns: int) -> list[dict]:
    """The records of the moves actually played (falls left out)."""
    return [r for r in seeded_records(players, seed, turns) if r["outcome"] != "fell"]


@functools.cache
def refused_effector_draw(players: tuple[str, str] = ("talos", "hyq"), seeds=range(1, 9)):
    """(seed, effector, colour, planner reason) of the first new game, in seed order, where
    player 0's effector given without a dot has no solution on the spinner's colour (the
    game's own planner decides, so this follows the planner as it improves)."""
    for seed in seeds:
        state = game.new_game(list(players), seed)
        for e in game.effectors_of(players[0]):
            try:
                game.play_turn(state, e)
            except game.MoveInfeasible as exc:
                return seed, e, exc.attempts[0]["colour"], exc.reason
    raise AssertionError(f"every effector-only first move of seeds {list(seeds)} has a solution")
