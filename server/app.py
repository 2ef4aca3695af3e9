"""HTTP API, per-game WebSocket stream and the browser pages.

`create_app(db_path)` builds the FastAPI application; `twister serve` (server/main.py) runs it
with uvicorn. The server adds no maths: turns run planner.game.engine.play_turn in worker processes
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

import asyncio
import contextlib
import hashlib
import hmac
import logging
import secrets
import sqlite3
import time
import zlib
from pathlib import Path
from typing import Annotated, Literal

from fastapi import Body, Depends, FastAPI, Path as PathParam, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, create_model
from starlette.exceptions import HTTPException as StarletteHTTPException
from typing_extensions import TypedDict

from planner.game import engine as game, records
from server import budget, cluster, dbcall, export, live, reaper, routes_play, store as store_mod, tokens
from server.errors import WORKER_FAILURES, ApiError, worker_error
from server.guard import Guard
from server.headers import SecurityHeaders
from server.limits import Limits
from server.metrics import METRICS
from server.stream import STATS, Hub
from server.viewcache import ViewCache
from server.workers import Workers

log = logging.getLogger("twister.server")

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
GAME_ID, MAX_TURN = live.GAME_ID, live.MAX_TURN


def meshcat_viewer_js() -> Path:
    import meshcat

    return Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"


def _error_response(status, error, message, field=None, headers=None, extra=None):
    return JSONResponse({"error": error, "field": field, "message": message, **(extra or {})},
                        status_code=status, headers=headers)


GameId = Annotated[str, PathParam(pattern=GAME_ID, description="game id")]
Turn = Annotated[int, PathParam(ge=0, le=MAX_TURN, description="turn number, from 0")]


# -- request bodies -----------------------------------------------------------------------------
_OPTION_TYPES = {bool: StrictBool, int: StrictInt, float: StrictFloat}  # StrictFloat takes ints too


def _new_game_model():
    docs = game.option_docs()
    fields = {
        "players": (list[Annotated[str, Field(min_length=1, max_length=64)]],
                    Field(default=["talos", "hyq"], min_length=2, max_length=2,
                          description="the two characters, player 0 first (see /api/characters)")),
        "seed": (StrictInt, Field(default=0, ge=0, lt=2 ** 63,
                                  description="seed of the spinner: same seed, same game")),
    }
    for key, default in game.default_options().items():
        typ = _OPTION_TYPES[type(default)]
        fields[key] = (typ | None, Field(default=None, description=f"{docs.get(key, '')} "
                                                                      f"(default {default})"))
    return create_model("NewGame", __config__=ConfigDict(extra="forbid"), **fields)


NewGame = _new_game_model()


class MoveRequest(BaseModel):
    """Empty body: spin and play (a draw with no solution is respun by the spinner). Or choose
    the effector and the dot (or a lift) yourself: played as chosen, or 422 `infeasible` with
    the reason and the game unchanged. An effector without a dot takes the spinner's colour;
    it is respun only with `"respin": true`, else refused like a chosen move."""

    model_config = ConfigDict(extra="forbid")
    effector: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        default=None, description="effector of the player to move; without dot the spinner "
                                  "picks the colour")
    dot: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        default=None, description="dot id '<colour>-<row>', e.g. red-2 (needs effector)")
    action: Literal["place", "lift"] | None = Field(
        default=None, description="'lift' takes the effector off the mat (option lift_spins)")
    respin: StrictBool = Field(
        default=False, description="with an effector and no dot: when the spinner's colour has "
                                   "no solution, let the spinner respin (another effector and "
                                   "colour, as for a spin) instead of answering 422 infeasible; "
                                   "the move record's respun_because then says why. Not with a "
                                   "dot or a lift")
    # the styles are read from game.STYLES at run time; pydantic takes it
    style: Literal[tuple(game.STYLES)] | None = Field(  # type: ignore[valid-type]
        default=None, description="the move's style, the transition points' cost of the paper "
                                  "(section 7.3): " + "; ".join(f"{k}: {v}" for k, v in
                                                               game.STYLES.items()) +
                                  ". Recorded in the move record's style")
    turn: Annotated[StrictInt, Field(ge=0, le=MAX_TURN)] | None = Field(
        default=None, description="expected turn number: 409 if the game is elsewhere (safe "
                                  "retries for scripts)")


# -- the application ----------------------------------------------------------------------------
class Service:
    """Everything the routes share: the store, the workers, the live channels, the locks."""

    def __init__(self, db_path: str, turn_workers: int | None = None,
                 turn_timeout: float = 120.0, limits: Limits | None = None,
                 broker: str | None = None):
        self.limits = limits or Limits()
        self.store = store_mod.open_store(db_path)
        self.turn_timeout = turn_timeout
        local = db_path in ("", ":memory:") or store_mod.is_server_url(db_path)
        pidfile = None if local else f"{db_path}.workers"
        leftovers = reaper.reap(pidfile)
        if leftovers:
            log.warning("killed %d worker processes a previous server left: %s", len(leftovers),
                        leftovers)
        self.workers = Workers(turn_workers, pidfile=pidfile,
                               heavy_workers=self.limits.heavy_workers,
                               heavy_nice=self.limits.heavy_nice)
        self.hub = Hub()
        self.computing: dict[str, dict] = {}      # in-memory turn locks: a crash frees them
        self._characters: dict | None = None
        self._player_objects: dict[tuple[str, int], bytes] = {}
        self._views = ViewCache(8, self.limits.view_cache_bytes)   # (game, turn) -> move view
        self.tasks: set[asyncio.Task] = set()
        self.cluster = cluster.Cluster(self, broker)   # shared store, queue, live streams

    def spawn(self, coro) -> asyncio.Task:
        t = asyncio.create_task(coro)
        self.tasks.add(t)
        t.add_done_callback(self._task_done)
        return t

    def _task_done(self, t: asyncio.Task) -> None:
        self.tasks.discard(t)
        if not t.cancelled() and t.exception() is not None:
            log.error("background task failed", exc_info=t.exception())

    async def close(self) -> None:
        for t in list(self.tasks):
            t.cancel()
        await self.cluster.close()
        self.workers.close()
        self.store.close()

    # -- games -------------------------------------------------------------------------------
    async def game_row(self, game_id: str):
        row = await dbcall.call(self.store, "get_game", game_id)
        if row is None:
            raise ApiError(404, "not_found", f"no game {game_id!r}", "id")
        return row

    def authorize(self, row, creds: HTTPAuthorizationCredentials | None,
                  side: int | None = None) -> None:
        """The game's token, or a player's token (server/tokens.py) for `side` (any side
        when None)."""
        if creds is None or not creds.credentials:
            raise ApiError(401, "unauthorized", "send the game's token as 'Authorization: Bearer "
                           "<token>'", "Authorization", {"WWW-Authenticate": "Bearer"})
        if hmac.compare_digest(_hash(creds.credentials), row.token_hash):
            return
        player = tokens.side_of(creds.credentials, row.token_hash)
        if player is None:
            raise ApiError(403, "forbidden", "this token does not play this game", "Authorization")
        if side is not None and player != side:
            raise ApiError(403, "forbidden", f"this token plays player {player}; it is player "
                           f"{side}'s turn", "Authorization")

    async def characters(self) -> dict:
        if self._characters is None:
            self._characters = await self.workers.characters()
        return self._characters

    # -- the live scene ------------------------------------------------------------------------
    async def ensure_scene(self, game_id: str, state: dict):
        """The game's channel, its scene built once: mat, players at their poses, the last move.
        The channel is kept while the scene is built; forgotten after if nobody joined it."""
        channel = self.hub.get(game_id)
        channel.joining += 1
        try:
            await self.cluster.watch(game_id)   # before the scene is read: no move missed
            async with channel.scene_lock:
                if not channel.ready.is_set():
                    state = await self.cluster.current(game_id, channel, state)
                    await self._build_scene(channel, game_id, state)
        finally:
            channel.joining -= 1
            asyncio.get_running_loop().call_soon(self.hub.release, game_id)
        return channel

    async def _build_scene(self, channel, game_id: str, state: dict) -> None:
        channel.last_state = game.public_state(state)
        channel.set_static(await self.workers.static_scene(state["mat"]))
        for p in state["players"]:
            await self._set_player(channel, p)
        if state["turn"] > 0:
            turn = state["turn"] - 1
            view = await self.move_view(game_id, turn, state)
            if view is not None:
                channel.overlay = view["overlay"]
                channel.broadcast_bytes(channel.overlay)
        channel.ready.set()

    async def _set_player(self, channel, p: dict) -> None:
        key = (p["character"], p["index"])
        cached = self._player_objects.get(key)
        out = await self.workers.player_scene(p["character"], p["index"], p["q"])
        if cached is None:
            cached = self._player_objects[key] = out["objects"]
        channel.set_player(p["index"], cached, out["pose"])

    async def move_view(self, game_id: str, turn: int, state_after: dict | None = None):
        key = (game_id, turn)
        cached = self._views.get(key)
        if cached is not None:
            return cached
        record = await dbcall.call(self.store, "get_move", game_id, turn)
        if record is None:
            return None
        motion = await asyncio.to_thread(self.store.get_motion, game_id, turn)
        final_q = None
        if state_after is not None:
            final_q = state_after["players"][record["player"]]["q"]
        view = await self.workers.move_view(record, motion, record["character"], record["player"],
                                            final_q)
        self._views.put(key, view)
        return view

    async def show_move(self, game_id: str, turn: int, new_state: dict) -> None:
        channel = self.hub.find(game_id)
        if channel is None or not channel.ready.is_set():
            return  # nobody watches: the scene is built when someone joins
        view = await self.move_view(game_id, turn, new_state)
        if view is not None:
            await channel.play(view, view.get("final"))


def _storage_error(exc: Exception) -> ApiError:
    return ApiError(503, "storage_error", f"the database failed: {' '.join(str(exc).split())}; "
                    "nothing was changed, retry later", None, {"Retry-After": "5"})


def _bearer_credentials(header: str | None) -> HTTPAuthorizationCredentials | None:
    """What HTTPBearer(auto_error=False) makes of an Authorization header."""
    scheme, _, token = (header or "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return HTTPAuthorizationCredentials(scheme=scheme, credentials=token.strip())


def _hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _field_of(error: dict) -> str | None:
    if error.get("type") == "json_invalid":
        return "body"   # its loc holds a character position, not a field
    parts = [str(p) for p in error.get("loc", ()) if p not in ("body", "query", "path", "header")]
    return ".".join(parts) or ("body" if "body" in error.get("loc", ()) else None)


bearer = HTTPBearer(auto_error=False, description="the token returned when the game was created")


def create_app(db_path: str = "twister.sqlite", turn_workers: int | None = None,
               turn_timeout: float = 120.0, limits: Limits | None = None,
               broker: str | None = None) -> FastAPI:
    service_box: dict = {}

    @contextlib.asynccontextmanager
    async def lifespan(app):
        svc = Service(db_path, turn_workers, turn_timeout, limits, broker)
        svc.workers.warm(turns=broker is None)
        svc.cluster.start()
        service_box["svc"] = svc
        app.state.service = svc
        try:
            yield
        finally:
            await svc.close()

    # /docs with Swagger UI's files from this server (server/routes_play.py), no CDN
    app = FastAPI(title="twister", version="1", lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Legged characters play Twister; every move synthesised by 2PAC. "
                              "Errors are JSON {error, field, message}.")

    def svc() -> Service:
        return service_box["svc"]

    async def authorize_header(game_id: str, header: str | None) -> None:
        s = svc()
        try:
            row = await s.game_row(game_id)
        except sqlite3.Error as exc:
            raise _storage_error(exc) from None
        s.authorize(row, _bearer_credentials(header))

    app.add_middleware(SecurityHeaders)
    app.add_middleware(Guard, max_body=(limits or Limits()).max_body, authorize=authorize_header)
    _error_handlers(app)
    _service_routes(app, svc)
    _game_routes(app, svc)
    _move_routes(app, svc)
    _pages(app, svc)
    routes_play.register(app, svc, _call)   # before /static: it mounts /static/swagger
    export.register(app, svc, _call)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


def _error_handlers(app: FastAPI) -> None:
    """Every error is JSON and names what is wrong."""
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        METRICS.error(exc.error)
        return _error_response(exc.status, exc.error, exc.message, exc.field, exc.headers, exc.extra)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError):
        errors = exc.errors()
        first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
        field = _field_of(first)
        detail = [{"field": _field_of(e), "message": e.get("msg", "")} for e in errors]
        METRICS.error("invalid")
        return JSONResponse({"error": "invalid", "field": field,
                             "message": f"{field or 'body'}: {first.get('msg', 'invalid')}",
                             "errors": detail}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return _error_response(exc.status_code, code, str(exc.detail), None,
                               getattr(exc, "headers", None))

    @app.exception_handler(sqlite3.Error)
    async def _storage(request: Request, exc: sqlite3.Error):
        log.error("storage error on %s %s: %s", request.method, request.url.path, exc)
        METRICS.error("storage_error")
        err = _storage_error(exc)
        return _error_response(err.status, err.error, err.message, err.field, err.headers)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        # Starlette calls this handler inside its `except` block: the traceback is there
        log.exception("unexpected error on %s %s", request.method, request.url.path)  # noqa: LOG004
        METRICS.error("internal")
        return _error_response(500, "internal", f"unexpected server error: {type(exc).__name__}")


def _service_routes(app: FastAPI, svc) -> None:
    @app.head("/healthz", include_in_schema=False)
    async def healthz_head():
        return Response(status_code=200)

    @app.get("/healthz", tags=["service"])
    async def healthz():
        """The database's, the broker's and the workers' status: 503 when one cannot be used."""
        status, body = await cluster.health(svc())
        return JSONResponse(body, status_code=status)

    @app.get("/metrics", tags=["service"], response_class=Response)
    async def metrics():
        """Prometheus text format: turns, turn seconds, queue depth, viewers, errors by kind."""
        return Response(await cluster.metrics_text(svc()),
                        media_type="text/plain; version=0.0.4; charset=utf-8")

    @app.get("/api/stats", tags=["service"])
    async def stats():
        """Server time spent per streamed frame, over the frames streamed so far."""
        return {"stream": STATS.summary()}


def _game_routes(app: FastAPI, svc) -> None:
    @app.get("/api/characters", tags=["games"])
    async def characters():
        """The characters, their effectors, and the game options with their defaults."""
        return await _call(svc().characters())

    @app.get("/api/games", tags=["games"])
    async def list_games(limit: Annotated[int, Query(ge=1, le=200)] = 50,
                         offset: Annotated[int, Query(ge=0, le=10 ** 9)] = 0):
        return {"games": await dbcall.call(svc().store, "list_games", limit, offset)}

    @app.post("/api/games", status_code=201, tags=["games"])
    # NewGame is built by create_model from the game options
    async def create_game(body: Annotated[NewGame | None, Body()] = None):  # type: ignore[valid-type]
        """Create a game. Returns its id, the secret token that plays it (both sides), one
        token per player (`player_tokens`, each playing its own side only), and its state."""
        s = svc()
        data: dict = body.model_dump() if body is not None else {}
        players = data.pop("players", ["talos", "hyq"])
        seed = data.pop("seed", 0)
        options = {k: v for k, v in data.items() if v is not None}
        try:
            budget.check(options, game.default_options(), s.limits.frame_budget,
                         s.limits.posture_budget)
            state = await s.workers.new_game(players, seed, options)
        except WORKER_FAILURES as exc:
            raise worker_error(exc, planner="the planner could not set up this game: ",
                               field=_option_field) from None
        game_id = secrets.token_urlsafe(9)
        token = secrets.token_urlsafe(24)
        await asyncio.to_thread(s.store.create_game, game_id, _hash(token), state)
        return {"id": game_id, "token": token, "state": game.public_state(state),
                "view": f"/games/{game_id}",
                "player_tokens": [tokens.player_token(_hash(token), i) for i in (0, 1)]}

    @app.get("/api/games/{game_id}", tags=["games"])
    async def get_game(game_id: GameId):
        """The game's state: players (characters, contacts on dots, configurations), whose turn
        it is, the mat, status and result; `computing` tells a turn is being computed."""
        s = svc()
        row = await s.game_row(game_id)
        return {"id": game_id, "state": game.public_state(row.state),
                "computing": s.computing.get(game_id) or row.computing, "created": row.created,
                "updated": row.updated}


class MoveList(TypedDict):
    moves: list[records.MoveSummary]


def _move_routes(app: FastAPI, svc) -> None:
    @app.post("/api/games/{game_id}/moves", tags=["moves"], response_model=records.MoveSummary)
    async def play_move(game_id: GameId,
                        body: Annotated[MoveRequest | None, Body()] = None,
                        creds: HTTPAuthorizationCredentials | None = Depends(bearer)):
        """Play one turn for the player to move: empty body = spin and play. Returns the move
        record without its frames (GET .../motion)."""
        s = svc()
        row = await s.game_row(game_id)
        s.authorize(row, creds, row.state["to_move"])
        req = body or MoveRequest()
        if game_id in s.computing:
            raise ApiError(409, "busy", f"turn {s.computing[game_id]['turn']} of this game is "
                                        "being computed", "game")
        state = row.state
        if state["status"] != "playing":
            raise ApiError(409, "finished", "the game is finished", "game")
        if req.turn is not None and req.turn != state["turn"]:
            raise ApiError(409, "stale_turn", f"the game is at turn {state['turn']}, not "
                                              f"{req.turn}", "turn")
        if s.store.shared:   # other processes play this game too: the lock is the database's
            return await s.cluster.play_move(game_id, state, req)
        return await _play_here(s, game_id, state, req)

    @app.get("/api/games/{game_id}/moves", tags=["moves"], response_model=MoveList)
    async def list_moves(game_id: GameId):
        s = svc()
        await s.game_row(game_id)
        return {"moves": await asyncio.to_thread(s.store.list_moves, game_id)}

    @app.get("/api/games/{game_id}/moves/{turn}", tags=["moves"], response_model=records.MoveSummary)
    async def get_move(game_id: GameId, turn: Turn):
        s = svc()
        await s.game_row(game_id)
        record = await dbcall.call(s.store, "get_move", game_id, turn)
        if record is None:
            raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
        return record

    @app.get("/api/games/{game_id}/moves/{turn}/motion", tags=["moves"],
             response_model=records.MotionRecord)
    async def get_motion(game_id: GameId, turn: Turn):
        """The frames of a move: {rate, times, curve_times (the COM curve's time each frame was made for), q (one configuration per frame), com}."""  # noqa: E501 - /docs text
        s = svc()
        await s.game_row(game_id)
        exists, blob = await dbcall.call(s.store, "get_motion_blob", game_id, turn)
        if not exists:
            raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
        if blob is None:
            return {"rate": None, "times": [], "curve_times": [], "q": [], "com": []}
        return Response(zlib.decompress(blob), media_type="application/json")

    @app.post("/api/games/{game_id}/moves/{turn}/replay", status_code=202, tags=["moves"])
    async def replay_move(game_id: GameId, turn: Turn,
                          creds: HTTPAuthorizationCredentials | None = Depends(bearer)):
        """Replay a past move to every viewer of the game (one viewer alone: send
        {"type": "replay", "turn": N} on the stream)."""
        s = svc()
        row = await s.game_row(game_id)
        s.authorize(row, creds)
        if await dbcall.call(s.store, "get_move", game_id, turn) is None:
            raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
        view = await _call(s.move_view(game_id, turn))
        current = row.state["players"][view["player"]]["q"]
        character = row.state["players"][view["player"]]["character"]
        final = (await _call(s.workers.player_scene(character, view["player"], current)))["pose"]
        channel = await _call(s.ensure_scene(game_id, row.state))
        await s.cluster.replay(game_id, channel, view, final)
        return {"turn": turn, "frames": len(view["frames"]), "rate": view["rate"],
                "viewers": len(channel.viewers)}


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
            channel.broadcast_event("turn_failed", turn=info["turn"], error=exc.error,
                                    field=exc.field, message=exc.message)
        raise
    finally:
        s.computing.pop(game_id, None)
        if channel:
            channel.computing = None
            s.hub.release(game_id)
    record = out["record"]
    if out.get("view") is not None:   # packed by the turn's worker (someone watches)
        s._views.put((game_id, record["turn"]), out["view"])
    if channel:
        channel.set_state(game.public_state(out["state"]))
        channel.broadcast_event("move", record=record)
        s.spawn(s.show_move(game_id, record["turn"], out["state"]))
    return record


async def _computed_and_recorded(s: Service, game_id: str, state: dict, req: MoveRequest, info: dict,
                                 view: bool) -> dict:
    try:
        # A turn that never returns must not hold the game's lock forever; its
        # worker's late result is dropped and the game stays where it was.
        out = await asyncio.wait_for(
            s.workers.play_turn(state, req.effector, req.dot, req.action, req.respin,
                                req.style or "nearest", view=view),
            timeout=s.turn_timeout)
    except (TimeoutError, *WORKER_FAILURES) as exc:
        raise worker_error(exc, planner="the planner failed on this turn; the game is "
                           "unchanged: ", turn=True, turn_timeout=s.turn_timeout) from None
    try:
        await asyncio.to_thread(s.store.record_move, game_id, state["turn"], out["state"],
                                out["record"], out["motion_blob"])
        METRICS.turn(time.time() - info["started"])
    except store_mod.StaleTurn as exc:
        raise ApiError(409, "stale_turn", str(exc), "turn") from None
    except sqlite3.Error as exc:
        raise _storage_error(exc) from None
    return out


def _pages(app: FastAPI, svc) -> None:
    """The live view's WebSocket and the browser pages."""
    @app.websocket("/api/games/{game_id}/stream")
    async def stream(websocket: WebSocket, game_id: str):
        await live.serve_viewer(svc(), websocket, game_id)

    @app.get("/", include_in_schema=False)
    async def index():
        return FileResponse(STATIC_DIR / "index.html")

    @app.get("/games/{game_id}", include_in_schema=False)
    async def game_page(game_id: str):
        if not _valid_id(game_id) or await dbcall.call(svc().store, "get_game", game_id) is None:
            return HTMLResponse("<!doctype html><title>twister: no such game</title>"
                                "<p>No such game. <a href='/'>Start one</a>.</p>", status_code=404)
        return FileResponse(STATIC_DIR / "game.html")

    @app.get("/static/meshcat/main.min.js", include_in_schema=False)
    async def meshcat_js():
        return FileResponse(meshcat_viewer_js(), media_type="application/javascript")


async def _call(coro):
    """Await a worker call from a read-only route, mapping worker failures to JSON errors."""
    try:
        return await coro
    except WORKER_FAILURES as exc:
        raise worker_error(exc) from None


def _option_field(field: str) -> str:
    # options are top-level fields of POST /api/games
    return field[len("options."):] if field.startswith("options.") else field


def _valid_id(game_id: str) -> bool:
    import re

    return re.fullmatch(GAME_ID, game_id) is not None
