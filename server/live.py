"""One viewer's WebSocket on a game's stream: accept, send the scene, answer its messages.

A viewer may send `{"type": "ping"}` and `{"type": "replay", "turn": N}`, text frames only.
Every refusal is a close code with a reason, never an HTTP error or a traceback:
4404 unknown game, 1003 a binary frame, 1008 more messages than the rate limit allows,
1011 the scene could not be built; 1008 too for a viewer that reads too slowly (more than
--ws-send-buffer bytes waiting to be sent: server/stream.py). A viewer has at most one replay
running: a new one cancels the previous one.
"""

from __future__ import annotations

import json
import re
import sqlite3

from starlette.websockets import WebSocket, WebSocketDisconnect

from server import dbcall
from server.limits import RateLimit
from server.workers import InputError, PlannerError, WorkerLost

GAME_ID = r"^[A-Za-z0-9_-]{1,64}$"
MAX_TURN = 10**6
HELP = 'expected {"type": "replay", "turn": N} or {"type": "ping"}'


async def serve_viewer(s, websocket: WebSocket, game_id: str) -> None:
    await websocket.accept()  # a close before accept would be an HTTP 403 without a reason
    try:
        row = await dbcall.call(s.store, "get_game", game_id) if re.fullmatch(GAME_ID, game_id) else None
    except sqlite3.Error:
        await websocket.close(code=1011, reason="the database failed; retry later")
        return
    if row is None:
        await websocket.close(code=4404, reason="unknown game")
        return
    try:
        channel = await s.ensure_scene(game_id, row.state)
    except (PlannerError, WorkerLost, InputError) as exc:
        await websocket.send_text(json.dumps({"type": "error", "message": str(exc)}))
        await websocket.close(code=1011, reason="the scene could not be built")
        return
    # no await since the scene: the channel is still there
    viewer = channel.join(websocket, s.limits.ws_send_buffer)
    s.prefetch_next(game_id, row.state)  # someone watches: the next spin may be asked for soon
    try:
        await _read(s, websocket, channel, viewer, game_id)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        channel.leave(viewer)


async def _read(s, websocket, channel, viewer, game_id) -> None:
    limit = RateLimit(s.limits.ws_rate, s.limits.ws_burst)
    while True:
        msg = await websocket.receive()
        if msg["type"] == "websocket.disconnect":
            return
        if msg.get("text") is None:
            await websocket.close(code=1003, reason="binary frames are not accepted; send JSON text")
            return
        if not limit.allow():
            await websocket.close(
                code=1008, reason=f"too many messages: at most {s.limits.ws_rate:g} per second"
            )
            return
        await _message(s, channel, viewer, game_id, msg["text"])


async def _message(s, channel, viewer, game_id, text) -> None:
    try:
        msg = json.loads(text)
    except ValueError:
        msg = None
    if not isinstance(msg, dict) or msg.get("type") not in ("replay", "ping"):
        return _error(viewer, "type", HELP)
    if msg["type"] == "ping":
        return viewer.put("text", json.dumps({"type": "pong"}))
    turn = msg.get("turn")
    if isinstance(turn, bool) or not isinstance(turn, int) or not 0 <= turn <= MAX_TURN:
        return _error(viewer, "turn", "turn must be a move number")
    try:
        view = await s.move_view(game_id, turn)
    except (PlannerError, WorkerLost) as exc:
        view, err = None, str(exc)
    else:
        err = f"no move {turn} in this game"
    if view is None:
        return _error(viewer, "turn", err)
    channel.replay_to(viewer, view)


def _error(viewer, field: str, message: str) -> None:
    viewer.put("text", json.dumps({"type": "error", "field": field, "message": message}))
