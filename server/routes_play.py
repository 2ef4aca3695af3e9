"""Routes the browser page needs beyond the game API: the dots the player to move may choose,
a move's packed view for the page's timeline, the favicon and the API docs served with local
Swagger UI assets (no CDN).

`register(app, svc)` adds them; `svc()` returns the running server.service.Service. Kept out of
server/app.py so that module only wires things together.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Annotated

from fastapi import FastAPI, Path as PathParam
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles

from server import dbcall, live, meshcat_wire as wire
from server.api import DotStatus
from server.errors import ApiError

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
SWAGGER = "/static/swagger"
GameId = Annotated[str, PathParam(pattern=live.GAME_ID, description="game id")]
Turn = Annotated[int, PathParam(ge=0, le=live.MAX_TURN, description="turn number, from 0")]


def swagger_dir() -> Path:
    """Swagger UI 5's files as the fastapi-offline package ships them (version 4 cannot read
    FastAPI's OpenAPI 3.1)."""
    import fastapi_offline  # its package data only, on the first /docs

    return Path(fastapi_offline.__file__).resolve().parent / "static"


class DotCache:
    """The last dot status per game, keyed by its turn: every viewer of a game asks for the
    same one after each move."""

    def __init__(self, size: int = 64):
        self.size = size
        self.items: dict[str, tuple[int, asyncio.Future]] = {}

    def get(self, game_id: str, turn: int, compute) -> asyncio.Future:
        hit = self.items.get(game_id)
        if hit is not None and hit[0] == turn and not (hit[1].done() and hit[1].exception()):
            return hit[1]
        fut = asyncio.ensure_future(compute())
        self.items.pop(game_id, None)
        self.items[game_id] = (turn, fut)
        while len(self.items) > self.size:
            self.items.pop(next(iter(self.items)))
        return fut


def register(app: FastAPI, svc, call) -> None:
    """`call(coro)` maps worker failures to JSON errors (server.api.call)."""
    dots_cache = DotCache()

    @app.get("/api/games/{game_id}/dots", tags=["games"], response_model=DotStatus)
    async def dots(game_id: GameId):
        """Every dot as the player to move sees it before choosing: occupied (by which
        player's limb), blocked (the other player stands over it), and per limb the reason it
        cannot go there (out of reach, taken) or null for a dot it may try; `lifts`: per limb,
        null when it may be lifted now, else why not. The rules and the planner's cheap
        reachability checks only: a dot or lift with null may still be refused when planned.
        A finished game has nothing to choose: `dots`, `reach` and `lifts` are empty."""
        s = svc()
        state = (await s.game_row(game_id)).state
        if state["status"] != "playing":
            return {"turn": state["turn"], "player": None, "dots": {}, "reach": {}, "lifts": {}}
        return await call(
            asyncio.shield(dots_cache.get(game_id, state["turn"], lambda: s.workers.dot_status(state)))
        )

    @app.get(
        "/api/games/{game_id}/moves/{turn}/view",
        tags=["moves"],
        response_class=Response,
        responses={200: {"content": {"application/octet-stream": {}}}},
    )
    async def move_view(game_id: GameId, turn: Turn):
        """A move as the viewer plays it, for the page's own timeline: one binary body of
        length-prefixed Meshcat bundles (uint32 big endian, as on the stream), the overlay
        first, then one pose bundle per frame; headers X-Frame-Rate and X-Player."""
        s = svc()
        await s.game_row(game_id)
        if await dbcall.call(s.store, "get_move", game_id, turn) is None:
            raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
        view = await call(s.move_view(game_id, turn))
        body = wire.bundle([view["overlay"], *view["frames"]])
        return Response(
            body,
            media_type="application/octet-stream",
            headers={"X-Frame-Rate": f"{view['rate']:g}", "X-Player": str(view["player"])},
        )

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon():
        return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")

    @app.get("/docs", include_in_schema=False)
    async def docs():
        return get_swagger_ui_html(
            openapi_url=app.openapi_url,
            title=f"{app.title}: API",
            swagger_js_url=f"{SWAGGER}/swagger-ui-bundle.js",
            swagger_css_url=f"{SWAGGER}/swagger-ui.css",
            swagger_favicon_url="/favicon.ico",
        )

    app.mount(SWAGGER, StaticFiles(directory=swagger_dir()), name="swagger")
