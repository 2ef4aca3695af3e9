"""The browser pages, the Meshcat viewer's script and each game's live stream."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket
from fastapi.responses import FileResponse, HTMLResponse

from server import dbcall, live
from server.api import STATIC_DIR, meshcat_viewer_js, valid_id
from server.service import ServiceDep

router = APIRouter()


@router.websocket("/api/games/{game_id}/stream")
async def stream(s: ServiceDep, websocket: WebSocket, game_id: str):
    await live.serve_viewer(s, websocket, game_id)


@router.get("/", include_in_schema=False)
async def index():
    return FileResponse(STATIC_DIR / "index.html")


@router.get("/games/{game_id}", include_in_schema=False)
async def game_page(s: ServiceDep, game_id: str):
    if not valid_id(game_id) or await dbcall.call(s.store, "get_game", game_id) is None:
        return HTMLResponse(
            "<!doctype html><title>twister: no such game</title>"
            "<p>No such game. <a href='/'>Start one</a>.</p>",
            status_code=404,
        )
    return FileResponse(STATIC_DIR / "game.html")


@router.get("/static/meshcat/main.min.js", include_in_schema=False)
async def meshcat_js():
    return FileResponse(meshcat_viewer_js(), media_type="application/javascript")
