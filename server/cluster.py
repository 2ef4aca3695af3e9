"""What a replica does when it shares its games with other processes (a PostgreSQL store, and
with `--broker` Celery workers and Redis live streams): the turn lock in the database, turns
sent to the queue, live events through Redis; plus /healthz's status of those parts.

With the SQLite default none of this runs: server/routes/moves.py plays turns in this process.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import sqlite3
import time

from fastapi.responses import JSONResponse

from planner.game import engine as game
from server import dbcall, pubsub
from server.broker import Remote
from server.errors import ApiError, worker_error
from server.metrics import METRICS
from server.store import DatabaseUnavailable, StaleTurn
from server.workers import InputError, MoveInfeasible, PlannerError, WorkerLost

log = logging.getLogger("twister.cluster")
LEASE_MARGIN = 5.0  # a lease outlives the turn timeout by this much, when its replica died
HEALTH_DB_WAIT = 1.0  # /healthz waits this long for PostgreSQL before reporting it unreachable
WORKER_CHECK = 2.0  # seconds between two looks at the heartbeat of the worker computing a turn


class WorkerGone(Exception):
    """The worker process that claimed a turn is dead and nothing computes it any more."""


class Cluster:
    def __init__(self, service, broker_url: str | None):
        self.s = service
        self.broker_url = broker_url
        self.remote = Remote(broker_url, service.turn_timeout) if broker_url else None
        self.bus = pubsub.Bus(broker_url, service.hub, self._keep_view) if broker_url else None
        self.waiting = 0  # turns this replica took and waits for
        self.last_timing: dict[str, dict] = {}  # lease -> the worker's timings (ms)
        self.db_check: asyncio.Future | None = None  # /healthz's count of games, in flight
        self.db_check_started = 0.0

    def _keep_view(self, game_id: str, view: dict) -> None:
        self.s._views.put((game_id, view["turn"]), view)  # ready for replays here

    def start(self) -> None:
        if self.bus:
            self.bus.start()

    async def close(self) -> None:
        if self.bus:
            await self.bus.close()
        if self.remote:
            await self.remote.close()

    async def watch(self, game_id: str) -> None:
        if self.bus:
            await self.bus.watch(game_id)

    async def replay(self, game_id: str, channel, view: dict, final: bytes | None) -> None:
        """POST .../replay: the move played again to the game's viewers on every replica
        (through Redis; this replica's own viewers get it back from its subscription), or to
        this replica's viewers when there is no Redis or it cannot be reached."""
        if self.bus:
            try:
                await self.bus.publish(game_id, pubsub.replay_message(view, final))
                return
            except Exception as exc:
                log.warning("could not publish a replay of game %s: %s", game_id, exc)
        channel.play(view, final)

    async def current(self, game_id: str, channel, state: dict) -> dict:
        """The game's state for a scene built here for the first time, read again after this
        replica subscribed to its live channel (so no move falls between the read and the
        subscription), and the turn computing, from the database's turn lease: a viewer that
        joins while another replica or a worker computes a turn is told so (with Redis), as a
        late joiner of the single-process service is. Read again when a live message came
        meanwhile."""
        if not self.s.store.shared:
            return state
        for _ in range(3):
            seen = channel.messages
            try:
                row = await dbcall.call(self.s.store, "get_game", game_id)
            except sqlite3.Error:
                return state
            if row is None:
                return state
            if channel.messages == seen:
                # only with Redis: its end (move or turn_failed) reaches this channel
                if self.bus and channel.computing is None and row.computing is not None:
                    channel.computing = row.computing
                return row.state
        return state

    async def emit(self, game_id: str, data: bytes) -> None:
        """To every replica's viewers (through Redis), or to this one's when there is no Redis."""
        if self.bus:
            try:
                await self.bus.publish(game_id, data)
            except Exception as exc:  # viewers miss an event; the move itself is not at stake
                log.warning("could not publish to game %s: %s", game_id, exc)
            return
        channel = self.s.hub.find(game_id)
        if channel is not None:
            pubsub.apply(channel, *pubsub.unpack(data))

    # -- a turn ----------------------------------------------------------------------------
    async def play_move(self, game_id: str, state: dict, req) -> dict:
        s = self.s
        token = secrets.token_urlsafe(16)
        info = {"turn": state["turn"], "player": state["to_move"], "started": time.time()}
        try:
            # in the store's threads: an unreachable database must not stall the event loop
            took = await dbcall.call(
                s.store, "begin_turn", game_id, state["turn"], token, info, s.turn_timeout + LEASE_MARGIN
            )
        except sqlite3.Error as exc:
            raise ApiError(
                503,
                "storage_error",
                f"the database failed: {exc}; nothing was changed, retry later",
                None,
                {"Retry-After": "5"},
            ) from None
        if not took:
            raise await self._refused(game_id, state["turn"])
        # the viewers' notice goes out alongside the turn, not before it
        s.spawn(self.emit(game_id, pubsub.event_message("turn_started", **info)))
        self.waiting += 1
        try:
            if self.remote:
                record = await self._remote_turn(game_id, state, req, token)
            else:
                record = await self._local_turn(game_id, state, req, token)
        except Exception as exc:
            err = exc if isinstance(exc, ApiError) else ApiError(500, "internal", f"unexpected: {exc!r}")
            await self._release(game_id, token)
            await self.emit(
                game_id,
                pubsub.event_message(
                    "turn_failed", turn=info["turn"], error=err.error, field=err.field, message=err.message
                ),
            )
            raise
        finally:
            self.waiting -= 1
        METRICS.turn(time.time() - info["started"])
        return _answer(record, self.last_timing.pop(token, None))

    async def _refused(self, game_id: str, turn: int):
        row = await self.s.game_row(game_id)
        if row.computing is not None:
            return ApiError(
                409, "busy", f"turn {row.computing.get('turn')} of this game is being computed", "game"
            )
        if row.status != "playing":
            return ApiError(409, "finished", "the game is finished", "game")
        return ApiError(409, "stale_turn", f"the game is at turn {row.turn}, not {turn}", "turn")

    async def _release(self, game_id: str, token: str) -> bool:
        try:
            return await asyncio.to_thread(self.s.store.end_turn, game_id, token)
        except sqlite3.Error:
            return False  # the lease expires by itself

    async def _local_turn(self, game_id, state, req, token) -> dict:
        s = self.s
        try:
            out = await asyncio.wait_for(
                s.workers.play_turn(
                    state, req.effector, req.dot, req.action, req.respin, req.style or "nearest"
                ),
                timeout=s.turn_timeout,
            )
        except TimeoutError:
            raise _timeout(s.turn_timeout) from None
        except (InputError, PlannerError, WorkerLost) as exc:
            raise _outcome_error(_as_outcome(exc)) from None
        await self._record(game_id, state["turn"], out, token)

        await self.emit(game_id, pubsub.moved_message(out["record"], game.public_state(out["state"]), None))
        s.spawn(s.show_move(game_id, out["record"]["turn"], out["state"]))
        return out["record"]

    async def _record(self, game_id, from_turn, out, token) -> None:
        try:
            await asyncio.to_thread(
                self.s.store.record_move,
                game_id,
                from_turn,
                out["state"],
                out["record"],
                out["motion_blob"],
                token,
            )
        except StaleTurn as exc:
            raise ApiError(409, "stale_turn", str(exc), "turn") from None
        except sqlite3.Error as exc:
            raise _outcome_error({"storage_error": str(exc)}) from None

    async def _remote_turn(self, game_id, state, req, token) -> dict:
        job = {
            "game": game_id,
            "from_turn": state["turn"],
            "lease": token,
            "sent": time.time(),
            "effector": req.effector,
            "dot": req.dot,
            "action": req.action,
            "respin": req.respin,
            "style": req.style or "nearest",
        }
        try:
            out = await self._outcome(game_id, job)
        except WorkerGone as exc:
            return await self._settle(
                game_id,
                state["turn"],
                token,
                ApiError(
                    503, "worker_lost", f"{exc}; the game is unchanged, retry", None, {"Retry-After": "1"}
                ),
            )
        except Exception as exc:  # Redis unreachable, before or after the task was sent
            return await self._settle(
                game_id,
                state["turn"],
                token,
                ApiError(
                    503,
                    "broker_error",
                    f"the turn queue failed: {exc}; the game is unchanged, retry later",
                    None,
                    {"Retry-After": "5"},
                ),
            )
        if out is None:
            return await self._settle(game_id, state["turn"], token, _timeout(self.s.turn_timeout))
        if "ok" not in out:
            raise _outcome_error(out)
        if "timing_ms" in out:
            self.last_timing[token] = out["timing_ms"]
        return out["ok"]

    async def _outcome(self, game_id: str, job: dict) -> dict | None:
        """The worker's outcome (None: none within the turn timeout), or WorkerGone as soon as
        the worker process that claimed the turn is seen dead: a worker whose whole process
        tree was killed leaves its task in Redis's unacknowledged set until the visibility
        timeout, so nothing would come before the turn timeout."""
        remote = self.remote
        assert remote is not None  # only called with a broker
        run = asyncio.ensure_future(remote.run(job, self.s.turn_timeout))
        watch = asyncio.ensure_future(self._watch_worker(game_id, job["from_turn"]))
        try:
            await asyncio.wait({run, watch}, return_when=asyncio.FIRST_COMPLETED)
            if run.done() or not watch.done() or watch.exception() is not None:
                return await run
            raise WorkerGone(watch.result())
        finally:
            for t in (run, watch):
                if not t.done():
                    t.cancel()
            await asyncio.gather(run, watch, return_exceptions=True)

    async def _watch_worker(self, game_id: str, from_turn: int) -> str:
        """Returns (why) once the worker process named in the game's turn lease has no fresh
        heartbeat (server/broker.py: refreshed every 5 s, kept 15 s) while the lease still
        names it; runs until cancelled otherwise. A pool process that died has its task
        rejected back to the queue and claimed again by another process, which renames the
        lease's worker: only a task nobody computes any more ends here."""
        remote = self.remote
        assert remote is not None
        gone: str | None = None
        while True:
            await asyncio.sleep(WORKER_CHECK)
            try:
                row = await dbcall.call(self.s.store, "get_game", game_id)
                worker = (
                    (row.computing or {}).get("worker") if row is not None and row.turn == from_turn else None
                )
                alive = worker is None or await remote.alive(worker)
            except Exception:  # the database or Redis cannot tell: not a verdict
                continue
            if alive:
                gone = None
            elif gone == worker:  # seen dead twice in a row, the lease still naming it
                return f"the worker process computing this turn ({worker}) stopped"
            else:
                gone = worker

    async def _settle(self, game_id, from_turn, token, error) -> dict:
        """No outcome came: revoke the task and release the lease, so that it can no longer be
        recorded, and answer `error`; unless it was recorded meanwhile: then it is the answer."""
        try:
            await self.remote.revoke(token)  # type: ignore[union-attr]  # only called when self.remote is set
        except Exception as exc:
            log.warning("could not revoke turn %s: %s", token, exc)
        if await self._release(game_id, token):
            raise error
        try:
            record = await asyncio.to_thread(self.s.store.get_move, game_id, from_turn)
        except sqlite3.Error:
            record = None
        if record is None:
            raise error
        return record


def _answer(record: dict, timing: dict | None):
    """The record; when a worker computed it, a Server-Timing header with the turn's own wall
    (`compute`) and CPU time in its process, and the worker's queue wait, game load and record
    times, so a client can tell the turn from what the service adds around it."""

    if not timing:
        return record
    return JSONResponse(
        record,
        headers={"Server-Timing": ", ".join(f"{name};dur={value:.1f}" for name, value in timing.items())},
    )


def _as_outcome(exc) -> dict:
    if isinstance(exc, MoveInfeasible):
        return {
            "infeasible": {
                "field": exc.field,
                "message": exc.message,
                "reason": exc.reason,
                "plain": exc.plain,
                "attempts": exc.attempts,
            }
        }
    if isinstance(exc, InputError):
        return {"input_error": {"field": exc.field, "message": exc.message}}
    if isinstance(exc, PlannerError):
        return {"planner_error": str(exc)}
    return {"worker_lost": str(exc)}


def _outcome_error(out: dict) -> ApiError:
    """The API error for a worker's outcome that is not a move: the worker's failure made an
    exception again and answered by server/errors.worker_error, as in-process turns are."""
    if "storage_error" in out:
        return ApiError(
            503,
            "storage_error",
            f"the database failed: {out['storage_error']}; nothing was changed, retry later",
            None,
            {"Retry-After": "5"},
        )
    if "stale" in out:
        return ApiError(409, "stale_turn", out["stale"], "turn")
    return worker_error(
        _outcome_exception(out), turn=True, planner="the planner failed on this turn; the game is unchanged: "
    )


def _outcome_exception(out: dict) -> Exception:
    """The server.workers exception a worker's outcome stands for (see _as_outcome)."""
    if "infeasible" in out:
        e = out["infeasible"]
        return MoveInfeasible(e["field"], e["message"], e["reason"], e["plain"], e["attempts"])
    if "input_error" in out:
        e = out["input_error"]
        return InputError(e["field"], e["message"])
    if "planner_error" in out:
        return PlannerError(out["planner_error"])
    return WorkerLost(out.get("lost") or out.get("worker_lost", "the worker failed"))


def _timeout(seconds: float) -> ApiError:
    return worker_error(TimeoutError(), turn=True, turn_timeout=seconds)


# -- health and metrics -----------------------------------------------------------------------
async def health(s) -> tuple[int, dict]:
    """(HTTP status, body): 503 when the database or the broker cannot be reached."""
    body = {
        "status": "ok",
        "computing": len(s.computing),
        "turn_workers": s.workers.turns.workers,
        "viewers": sum(len(c.viewers) for c in s.hub.channels.values()),
    }
    kind = "postgresql" if s.store.shared else "sqlite"
    try:
        body["games"] = await _count_games(s)
        body["database"] = {"kind": kind, "ok": True}
    except sqlite3.Error as exc:
        body["database"] = {"kind": kind, "ok": False, "error": str(exc)}
        body["status"] = "degraded"
    cl = s.cluster
    if cl.remote is None:
        body["broker"] = None
        return (200 if body["status"] == "ok" else 503), body
    try:
        depth, workers = await asyncio.wait_for(
            asyncio.gather(cl.remote.queue_depth(), cl.remote.workers()), 3.0
        )
        body["broker"] = {"ok": True, "queue_depth": depth, "live_stream": cl.bus.connected}
        body["workers"] = {"alive": workers}
        if workers == 0 and body["status"] == "ok":
            body["status"] = "no_workers"
    except Exception as exc:
        body["broker"] = {"ok": False, "error": str(exc) or type(exc).__name__}
        body["status"] = "degraded"
    return (200 if body["status"] in ("ok", "no_workers") else 503), body


async def _count_games(s) -> int:
    """SQLite: counted in a thread, as always. PostgreSQL: one count in flight however many
    /healthz calls come, none waiting for it past HEALTH_DB_WAIT after it started, so that a
    database that stops answering is reported within a second and no pile of checks waits on
    it."""
    if not s.store.shared:
        return await asyncio.to_thread(s.store.count_games)
    cl, now = s.cluster, asyncio.get_running_loop().time()
    check = cl.db_check
    if check is None or check.done():
        check = cl.db_check = asyncio.ensure_future(s.store.call("count_games"))
        check.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieved
        cl.db_check_started = now
    try:  # a check already late is not waited for again
        return await asyncio.wait_for(
            asyncio.shield(check), max(0.0, cl.db_check_started + HEALTH_DB_WAIT - now)
        )
    except TimeoutError:
        raise DatabaseUnavailable(f"no answer within {HEALTH_DB_WAIT:g} s") from None


async def metrics_text(s) -> str:
    gauges = {
        "twister_websocket_clients": (
            "Viewers connected to this replica.",
            sum(len(c.viewers) for c in s.hub.channels.values()),
        ),
        "twister_turns_computing": (
            "Turns this replica is waiting for.",
            len(s.computing) + s.cluster.waiting,
        ),
    }
    if s.cluster.remote is not None:
        try:
            depth, workers = await asyncio.wait_for(
                asyncio.gather(s.cluster.remote.queue_depth(), s.cluster.remote.workers()), 3.0
            )
        except Exception:
            depth = workers = None
        gauges["twister_queue_depth"] = ("Turns waiting in the queue for a worker.", depth)
        gauges["twister_workers_alive"] = ("Worker processes with a fresh heartbeat.", workers)
    return METRICS.render(gauges)
