"""Moves: play one, list them, read one and its frames, replay one."""

from __future__ import annotations

import asyncio
import sqlite3
import time
import zlib
from typing import Annotated

from fastapi import APIRouter, Body, Depends
from fastapi.responses import Response
from fastapi.security import HTTPAuthorizationCredentials

from planner.game import engine as game, records
from server import dbcall, store as store_mod
from server.api import GameId, MoveList, MoveRequest, Turn, bearer, call, storage_error
from server.errors import WORKER_FAILURES, ApiError, worker_error
from server.metrics import METRICS
from server.service import Service, ServiceDep

router = APIRouter()


@router.post("/api/games/{game_id}/moves", tags=["moves"], response_model=records.MoveSummary)
async def play_move(
    s: ServiceDep,
    game_id: GameId,
    body: Annotated[MoveRequest | None, Body()] = None,
    creds: HTTPAuthorizationCredentials | None = Depends(bearer),
):
    """Play one turn for the player to move: empty body = spin and play. Returns the move
    record without its frames (GET .../motion)."""
    row = await s.game_row(game_id)
    s.authorize(row, creds, row.state["to_move"])
    req = body or MoveRequest()
    if game_id in s.computing:
        raise ApiError(
            409, "busy", f"turn {s.computing[game_id]['turn']} of this game is being computed", "game"
        )
    state = row.state
    if state["status"] != "playing":
        raise ApiError(409, "finished", "the game is finished", "game")
    if req.turn is not None and req.turn != state["turn"]:
        raise ApiError(409, "stale_turn", f"the game is at turn {state['turn']}, not {req.turn}", "turn")
    if s.store.shared:  # other processes play this game too: the lock is the database's
        return await s.cluster.play_move(game_id, state, req)
    return await _play_here(s, game_id, state, req)


@router.get("/api/games/{game_id}/moves", tags=["moves"], response_model=MoveList)
async def list_moves(s: ServiceDep, game_id: GameId):
    await s.game_row(game_id)
    return {"moves": await asyncio.to_thread(s.store.list_moves, game_id)}


@router.get("/api/games/{game_id}/moves/{turn}", tags=["moves"], response_model=records.MoveSummary)
async def get_move(s: ServiceDep, game_id: GameId, turn: Turn):
    await s.game_row(game_id)
    record = await dbcall.call(s.store, "get_move", game_id, turn)
    if record is None:
        raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
    return record


@router.get("/api/games/{game_id}/moves/{turn}/motion", tags=["moves"], response_model=records.MotionRecord)
async def get_motion(s: ServiceDep, game_id: GameId, turn: Turn):
    """The frames of a move: {rate, times, curve_times (the COM curve's time each frame was made for), q (one configuration per frame), com}."""  # noqa: E501 - /docs text
    await s.game_row(game_id)
    exists, blob = await dbcall.call(s.store, "get_motion_blob", game_id, turn)
    if not exists:
        raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
    if blob is None:
        return {"rate": None, "times": [], "curve_times": [], "q": [], "com": []}
    return Response(zlib.decompress(blob), media_type="application/json")


@router.post("/api/games/{game_id}/moves/{turn}/replay", status_code=202, tags=["moves"])
async def replay_move(
    s: ServiceDep, game_id: GameId, turn: Turn, creds: HTTPAuthorizationCredentials | None = Depends(bearer)
):
    """Replay a past move to every viewer of the game (one viewer alone: send
    {"type": "replay", "turn": N} on the stream)."""
    row = await s.game_row(game_id)
    s.authorize(row, creds)
    if await dbcall.call(s.store, "get_move", game_id, turn) is None:
        raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
    view = await call(s.move_view(game_id, turn))
    current = row.state["players"][view["player"]]["q"]
    character = row.state["players"][view["player"]]["character"]
    final = (await call(s.workers.player_scene(character, view["player"], current)))["pose"]
    channel = await call(s.ensure_scene(game_id, row.state))
    await s.cluster.replay(game_id, channel, view, final)
    return {
        "turn": turn,
        "frames": len(view["frames"]),
        "rate": view["rate"],
        "viewers": len(channel.viewers),
    }


async def _play_here(s: Service, game_id: str, state: dict, req: MoveRequest) -> dict:
    """A turn computed by this process's workers, its game locked in `s.computing` (the
    embedded store: no other process plays it), recorded, then shown to the viewers."""
    info = {"turn": state["turn"], "player": state["to_move"], "started": time.time()}
    s.computing[game_id] = info
    channel = s.hub.find(game_id)
    try:
        if channel:
            channel.computing = info
            channel.broadcast_event("turn_started", **info)
        out = await _computed_and_recorded(s, game_id, state, req, info, view=channel is not None)
    except ApiError as exc:
        if channel:
            channel.broadcast_event(
                "turn_failed", turn=info["turn"], error=exc.error, field=exc.field, message=exc.message
            )
        raise
    finally:
        s.computing.pop(game_id, None)
        if channel:
            channel.computing = None
            s.hub.release(game_id)
    record = out["record"]
    s.prefetch_next(game_id, out["state"])
    if out.get("view") is not None:  # packed by the turn's worker (someone watches)
        s._views.put((game_id, record["turn"]), out["view"])
    if channel:
        channel.set_state(game.public_state(out["state"]))
        channel.broadcast_event("move", record=record)
        s.spawn(s.show_move(game_id, record["turn"], out["state"]))
    return record


async def _prefetched(s: Service, game_id: str, state: dict, req: MoveRequest) -> dict | None:
    """The spin computed ahead for this very state (server/prefetch.py), or None: not a
    plain spin, none computed, or it failed (then the turn is computed as usual, which gives
    the failure its own answer)."""
    spin = req.effector is None and req.dot is None and req.action is None and not req.respin
    if not spin or (req.style or "nearest") != "nearest":
        s.prefetch.drop(game_id)
        return None
    task = s.prefetch.take(game_id, state)
    if task is None:
        return None
    try:
        with s.prefetch.awaited():
            out = await asyncio.wait_for(asyncio.shield(task), timeout=s.turn_timeout)
    except TimeoutError:
        raise
    except Exception:
        return None
    return out


async def _computed_and_recorded(
    s: Service, game_id: str, state: dict, req: MoveRequest, info: dict, view: bool
) -> dict:
    try:
        # A turn that never returns must not hold the game's lock forever; its
        # worker's late result is dropped and the game stays where it was.
        out = await _prefetched(s, game_id, state, req)
        if out is None:
            args = (state, req.effector, req.dot, req.action, req.respin, req.style or "nearest")
            with s.prefetch.paused():
                out = await asyncio.wait_for(s.workers.play_turn(*args, view=view), timeout=s.turn_timeout)
    except (TimeoutError, *WORKER_FAILURES) as exc:
        raise worker_error(
            exc,
            planner="the planner failed on this turn; the game is unchanged: ",
            turn=True,
            turn_timeout=s.turn_timeout,
        ) from None
    try:
        await asyncio.to_thread(
            s.store.record_move, game_id, state["turn"], out["state"], out["record"], out["motion_blob"]
        )
        METRICS.turn(time.time() - info["started"])
    except store_mod.StaleTurn as exc:
        raise ApiError(409, "stale_turn", str(exc), "turn") from None
    except sqlite3.Error as exc:
        raise storage_error(exc) from None
    return out
