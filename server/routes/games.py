"""Characters and games: list, create, read."""

from __future__ import annotations

import asyncio
import secrets
from typing import Annotated

from fastapi import APIRouter, Body, Query

from planner.game import engine as game
from server import budget, dbcall, tokens
from server.api import GameId, NewGame, call, option_field, token_hash
from server.errors import WORKER_FAILURES, worker_error
from server.service import ServiceDep

router = APIRouter()


@router.get("/api/characters", tags=["games"])
async def characters(s: ServiceDep):
    """The characters, their effectors, and the game options with their defaults."""
    return await call(s.characters())


@router.get("/api/games", tags=["games"])
async def list_games(
    s: ServiceDep,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
):
    return {"games": await dbcall.call(s.store, "list_games", limit, offset)}


@router.post("/api/games", status_code=201, tags=["games"])
# NewGame is built by create_model from the game options
async def create_game(s: ServiceDep, body: Annotated[NewGame | None, Body()] = None):
    """Create a game. Returns its id, the secret token that plays it (both sides), one
    token per player (`player_tokens`, each playing its own side only), and its state."""
    data: dict = body.model_dump() if body is not None else {}
    players = data.pop("players", ["talos", "hyq"])
    seed = data.pop("seed", 0)
    options = {k: v for k, v in data.items() if v is not None}
    try:
        budget.check(options, game.default_options(), s.limits.frame_budget, s.limits.posture_budget)
        state = await s.workers.new_game(players, seed, options)
    except WORKER_FAILURES as exc:
        raise worker_error(
            exc, planner="the planner could not set up this game: ", field=option_field
        ) from None
    game_id = secrets.token_urlsafe(9)
    token = secrets.token_urlsafe(24)
    await asyncio.to_thread(s.store.create_game, game_id, token_hash(token), state)
    return {
        "id": game_id,
        "token": token,
        "state": game.public_state(state),
        "view": f"/games/{game_id}",
        "player_tokens": [tokens.player_token(token_hash(token), i) for i in (0, 1)],
    }


@router.get("/api/games/{game_id}", tags=["games"])
async def get_game(s: ServiceDep, game_id: GameId):
    """The game's state: players (characters, contacts on dots, configurations), whose turn
    it is, the mat, status and result; `computing` tells a turn is being computed."""
    row = await s.game_row(game_id)
    return {
        "id": game_id,
        "state": game.public_state(row.state),
        "computing": s.computing.get(game_id) or row.computing,
        "created": row.created,
        "updated": row.updated,
    }
