"""Seeded games shared by the tests that read their move records (played once per run)."""
from __future__ import annotations

import functools

from planner import game


@functools.lru_cache(maxsize=None)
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
