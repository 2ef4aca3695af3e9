"""The service's shared state (store, workers, live channels, turn locks) and the route
dependency that hands it to a route (`ServiceDep`)."""

from __future__ import annotations

import asyncio
import hmac
import logging
from typing import Annotated

from fastapi import Depends
from fastapi.security import HTTPAuthorizationCredentials
from starlette.requests import HTTPConnection

from planner.game import engine as game
from server import cluster, dbcall, reaper, store as store_mod, tokens
from server.api import token_hash
from server.errors import ApiError
from server.limits import Limits
from server.prefetch import Prefetch
from server.stream import Hub
from server.viewcache import ViewCache
from server.workers import Workers

log = logging.getLogger("twister.server")


class Service:
    """Everything the routes share: the store, the workers, the live channels, the locks."""

    def __init__(
        self,
        db_path: str,
        turn_workers: int | None = None,
        turn_timeout: float = 120.0,
        limits: Limits | None = None,
        broker: str | None = None,
    ):
        self.limits = limits or Limits()
        self.store = store_mod.open_store(db_path)
        self.turn_timeout = turn_timeout
        local = db_path in ("", ":memory:") or store_mod.is_server_url(db_path)
        pidfile = None if local else f"{db_path}.workers"
        leftovers = reaper.reap(pidfile)
        if leftovers:
            log.warning("killed %d worker processes a previous server left: %s", len(leftovers), leftovers)
        self.workers = Workers(
            turn_workers,
            pidfile=pidfile,
            heavy_workers=self.limits.heavy_workers,
            heavy_nice=self.limits.heavy_nice,
            prefetch_nice=self.limits.prefetch_nice,
        )
        # next spins computed while moves play: only where this process alone plays its games
        self.prefetch = Prefetch(
            self.workers.prefetch_spin,
            self.workers.prefetch.pids,
            self.limits.prefetch_nice,
            enabled=bool(self.limits.prefetch) and not self.store.shared and broker is None,
        )
        # a game nobody watches keeps no next spin (and has none computed: see prefetch_next)
        self.hub = Hub(on_forget=self.prefetch.drop)
        self.computing: dict[str, dict] = {}  # in-memory turn locks: a crash frees them
        self._characters: dict | None = None
        self._player_objects: dict[tuple[str, int], bytes] = {}
        self._views = ViewCache(8, self.limits.view_cache_bytes)  # (game, turn) -> move view
        self.tasks: set[asyncio.Task] = set()
        self.cluster = cluster.Cluster(self, broker)  # shared store, queue, live streams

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
        self.prefetch.close()
        for t in list(self.tasks):
            t.cancel()
        await self.cluster.close()
        self.workers.close()
        self.store.close()

    def prefetch_next(self, game_id: str, state: dict) -> None:
        """Start computing the next spin of a watched game (server/prefetch.py): one just
        moved, or one a viewer just joined (unless a spin of that turn or a later one is under
        way). Not for a game nobody watches (a script's turns are computed when asked: nothing
        in vain), nor for a game whose turns cost more than the default game's."""
        try:
            watched = self.hub.find(game_id) is not None
            if watched and self.workers.pool_for(state.get("options") or {}) is self.workers.turns:
                self.prefetch.start(game_id, state)
            else:
                self.prefetch.drop(game_id)
        except Exception:  # an optimisation: it must never fail the request that recorded the move
            log.exception("could not start the next spin of game %s", game_id)
            self.prefetch.drop(game_id)

    # -- games -------------------------------------------------------------------------------
    async def game_row(self, game_id: str):
        row = await dbcall.call(self.store, "get_game", game_id)
        if row is None:
            raise ApiError(404, "not_found", f"no game {game_id!r}", "id")
        return row

    def authorize(self, row, creds: HTTPAuthorizationCredentials | None, side: int | None = None) -> None:
        """The game's token, or a player's token (server/tokens.py) for `side` (any side
        when None)."""
        if creds is None or not creds.credentials:
            raise ApiError(
                401,
                "unauthorized",
                "send the game's token as 'Authorization: Bearer <token>'",
                "Authorization",
                {"WWW-Authenticate": "Bearer"},
            )
        if hmac.compare_digest(token_hash(creds.credentials), row.token_hash):
            return
        player = tokens.side_of(creds.credentials, row.token_hash)
        if player is None:
            raise ApiError(403, "forbidden", "this token does not play this game", "Authorization")
        if side is not None and player != side:
            raise ApiError(
                403,
                "forbidden",
                f"this token plays player {player}; it is player {side}'s turn",
                "Authorization",
            )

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
            await self.cluster.watch(game_id)  # before the scene is read: no move missed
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
        view = await self.workers.move_view(record, motion, record["character"], record["player"], final_q)
        self._views.put(key, view)
        return view

    async def show_move(self, game_id: str, turn: int, new_state: dict) -> None:
        channel = self.hub.find(game_id)
        if channel is None or not channel.ready.is_set():
            return  # nobody watches: the scene is built when someone joins
        view = await self.move_view(game_id, turn, new_state)
        if view is not None:
            await channel.play(view, view.get("final"))


def get_service(conn: HTTPConnection) -> Service:
    """The running Service (set on the application by create_app's lifespan)."""
    return conn.app.state.service


ServiceDep = Annotated[Service, Depends(get_service)]
