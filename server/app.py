"""HTTP API, per-game WebSocket stream and the browser pages.

`create_app(db_path)` builds the FastAPI application from the routers of server/routes/ (the
running Service of server/service.py is their dependency); `twister serve` (server/main.py) runs
it with uvicorn. The server adds no maths: turns run planner.game.engine.play_turn in worker processes
(server/workers.py), states and moves go to SQLite as they happen (server/store.py), and
viewers get Meshcat messages (server/stream.py, server/scene.py).

Errors are JSON `{"error": code, "field": name-or-null, "message": text}`:
400/422 bad input (the field named), 422 infeasible (a chosen move has no solution: the
field chosen, the reason, the draw tried; nothing is stored, the turn and the spinner are
unchanged), 401 missing token, 403 wrong token, 404 unknown game or
move, 409 a turn of this game is already computing / the game is finished / `turn` is stale,
413 a body larger than --max-body (refused before it is read; tokens too are checked first),
422 planner_failed (the planner raised; the game is unchanged), 503 worker_lost (retry) or
storage_error (the database failed, its reason given; nothing was changed).
"""

from __future__ import annotations

import contextlib
import logging
import sqlite3

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from server import export, routes_play
from server.api import STATIC_DIR, bearer_credentials, call, error_response, field_of, storage_error
from server.errors import ApiError
from server.guard import Guard
from server.headers import SecurityHeaders
from server.limits import Limits
from server.metrics import METRICS
from server.routes import games, moves, pages, service as service_routes
from server.service import Service

log = logging.getLogger("twister.server")


def create_app(
    db_path: str = "twister.sqlite",
    turn_workers: int | None = None,
    turn_timeout: float = 120.0,
    limits: Limits | None = None,
    broker: str | None = None,
) -> FastAPI:
    service_box: dict = {}

    @contextlib.asynccontextmanager
    async def lifespan(app):
        svc = Service(db_path, turn_workers, turn_timeout, limits, broker)
        svc.workers.warm(turns=broker is None, prefetch=svc.prefetch.enabled)
        svc.cluster.start()
        service_box["svc"] = svc
        app.state.service = svc
        try:
            yield
        finally:
            await svc.close()

    # /docs with Swagger UI's files from this server (server/routes_play.py), no CDN
    app = FastAPI(
        title="twister",
        version="1",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        description="Legged characters play Twister; every move synthesised by 2PAC. "
        "Errors are JSON {error, field, message}.",
    )

    def svc() -> Service:
        return service_box["svc"]

    async def authorize_header(game_id: str, header: str | None) -> None:
        s = svc()
        try:
            row = await s.game_row(game_id)
        except sqlite3.Error as exc:
            raise storage_error(exc) from None
        s.authorize(row, bearer_credentials(header))

    app.add_middleware(SecurityHeaders)
    app.add_middleware(Guard, max_body=(limits or Limits()).max_body, authorize=authorize_header)
    _error_handlers(app)
    for r in (service_routes, games, moves, pages):
        app.include_router(r.router)
    routes_play.register(app, svc, call)  # before /static: it mounts /static/swagger
    export.register(app, svc, call)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


def _error_handlers(app: FastAPI) -> None:
    """Every error is JSON and names what is wrong."""

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        METRICS.error(exc.error)
        return error_response(exc.status, exc.error, exc.message, exc.field, exc.headers, exc.extra)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError):
        errors = exc.errors()
        first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
        field = field_of(first)
        detail = [{"field": field_of(e), "message": e.get("msg", "")} for e in errors]
        METRICS.error("invalid")
        return JSONResponse(
            {
                "error": "invalid",
                "field": field,
                "message": f"{field or 'body'}: {first.get('msg', 'invalid')}",
                "errors": detail,
            },
            status_code=422,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return error_response(exc.status_code, code, str(exc.detail), None, getattr(exc, "headers", None))

    @app.exception_handler(sqlite3.Error)
    async def _storage(request: Request, exc: sqlite3.Error):
        log.error("storage error on %s %s: %s", request.method, request.url.path, exc)
        METRICS.error("storage_error")
        err = storage_error(exc)
        return error_response(err.status, err.error, err.message, err.field, err.headers)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        # Starlette calls this handler inside its `except` block: the traceback is there
        log.exception("unexpected error on %s %s", request.method, request.url.path)  # noqa: LOG004
        METRICS.error("internal")
        return error_response(500, "internal", f"unexpected server error: {type(exc).__name__}")
