"""Turns computed by Celery workers through Redis (`twister serve --broker redis://...`).

The replica that takes a move request holds the game's turn lock in the database (a lease,
server/store_pg.py) and sends the turn to the queue as a task named by the lease token. A worker
process loads the game, computes the turn, and records the move and the state after it in one
transaction that also checks and releases that lease; then it publishes the move to the game's
live channel (server/pubsub.py) and pushes the outcome to a reply list the replica waits on
(BLPOP): no result backend, no polling.

Why nothing is lost or recorded twice:
- tasks are acknowledged late and rejected back to the queue when their worker process dies
  (task_acks_late, task_reject_on_worker_lost): a SIGKILLed worker's turn is computed again by
  another process, within the same lease;
- a move is recorded only while its lease holds it and only over the turn it was computed from,
  so a second delivery of the same task finds the move recorded and answers with that record,
  and a turn whose requester gave up (turn timeout: it released the lease and revoked the task)
  is never recorded after the player was told it was not;
- a message whose whole worker died (the Celery main process with its pool) waits in Redis's
  unacked set until the visibility timeout (the turn timeout plus a margin) and is then
  redelivered. The requester does not wait for it: it watches the heartbeat of the worker
  process its lease names (server/cluster.py: Cluster._watch_worker) and, once that heartbeat
  has expired with no other process claiming the turn, revokes the task, releases the lease and
  answers 503 worker_lost (within about 20 s of the kill; 504 at the turn timeout if no worker
  ever claimed it). The redelivery then records nothing: it finds its turn played since, or its
  lease released.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import sqlite3
import threading
import time
from typing import TYPE_CHECKING

from planner.characters import load_character
from planner.game import engine as game
from server import pubsub
from server.pubsub import Publisher
from server.store import StaleTurn, decode, open_store
from server.workers import _guarded, _move_view, _play_turn

if TYPE_CHECKING:
    from server.pubsub import Publisher

QUEUE = "twister.turns"
REPLY = "twister:reply:"
WORKER_KEY = "twister:worker:"  # one key per live worker process, refreshed by a heartbeat
HEARTBEAT = 5.0
TASK = "twister.play_turn"


def celery_app(broker_url: str, turn_timeout: float = 120.0):
    from celery import Celery  # the scale extra: only a PostgreSQL/Redis deployment loads it

    app = Celery("twister", broker=broker_url, set_as_current=False)
    app.conf.update(
        task_serializer="json",
        accept_content=["json"],
        task_ignore_result=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_default_queue=QUEUE,
        # a message whose whole worker died is looked for every 10 s (kombu's default scans
        # every 100 s), once it is older than the visibility timeout
        broker_transport_options={
            "visibility_timeout": int(turn_timeout) + 30,
            "unacked_restore_throttle": 1,
        },
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        # loading the characters in a fresh process takes a few seconds: past celery's default
        # 4 s a replaced process would be killed as if it hung
        worker_proc_alive_timeout=120.0,
    )
    app.task(name=TASK, bind=True)(_task)
    return app


# -- the worker side ------------------------------------------------------------------------------
class _WorkerContext:
    db: str | None = None
    broker: str | None = None
    store = None
    publisher: Publisher = None  # type: ignore[assignment]  # set by init_worker_process, before any task


CTX = _WorkerContext()


def init_worker_process() -> None:
    """In each worker process: its own database connection and Redis publisher, its heartbeat,
    the characters loaded (instant when the parent loaded them before forking)."""

    # set from the command line before the workers fork
    CTX.store = open_store(CTX.db)  # type: ignore[arg-type]
    # set from the command line before the workers fork
    CTX.publisher = Publisher(CTX.broker)  # type: ignore[arg-type]
    for name in ("talos", "hyq"):
        load_character(name)
    threading.Thread(target=_heartbeat, name="twister-heartbeat", daemon=True).start()


def _heartbeat() -> None:
    key = f"{WORKER_KEY}{socket.gethostname()}:{os.getpid()}"
    info = json.dumps({"host": socket.gethostname(), "pid": os.getpid()})
    while True:
        try:
            CTX.publisher.redis.set(key, info, ex=int(3 * HEARTBEAT))
        except Exception:  # Redis away: the key expires, /healthz counts this worker out
            pass
        time.sleep(HEARTBEAT)


def _task(self, job: dict) -> None:
    out, res = compute_and_record(CTX.store, job)
    if res is not None:  # the move event before the answer: the next turn_started follows it
        _publish(CTX.publisher, job["game"], lambda: _moved(res))
    r = CTX.publisher.redis
    r.rpush(job["reply"], json.dumps(out, allow_nan=False))
    r.expire(job["reply"], 600)
    if res is not None and CTX.publisher.watched(job["game"]):
        # the frames after it: the player's answer does not wait for the view to be built
        _publish(CTX.publisher, job["game"], lambda: _view(res))


def compute_and_record(store, job: dict) -> tuple[dict, dict | None]:
    """Compute the job's turn and record it under its lease: (the outcome as plain data, the
    computed move when it was recorded by this call)."""

    gid, from_turn, lease = job["game"], job["from_turn"], job["lease"]
    ms = {"queue": 1e3 * (time.time() - job.get("sent", time.time()))}  # clocks of two hosts
    try:
        t = time.perf_counter()
        row = store.get_game(gid)
        if row is not None and row.turn > from_turn:
            done = store.get_move(gid, from_turn)  # an earlier delivery of this task recorded it
            if done is not None:
                return {"ok": done, "redelivered": True}, None
        if row is None or not store.claim(gid, lease, {"worker": f"{socket.gethostname()}:{os.getpid()}"}):
            return {"lost": "the turn's lock was released (the request gave up)"}, None
        ms["load"] = 1e3 * (time.perf_counter() - t)
        t, cpu = time.perf_counter(), time.process_time()
        out = _compute(row.state, job)
        ms["compute"] = 1e3 * (time.perf_counter() - t)
        ms["cpu"] = 1e3 * (time.process_time() - cpu)
        if "ok" not in out:
            store.end_turn(gid, lease)
            return out, None
        res = out["ok"]
        t = time.perf_counter()
        store.record_move(gid, from_turn, res["state"], res["record"], res["motion_blob"], lease=lease)
        ms["record"] = 1e3 * (time.perf_counter() - t)
    except StaleTurn as exc:
        return {"stale": str(exc)}, None
    except sqlite3.Error as exc:  # store.DatabaseUnavailable
        return {"storage_error": str(exc)}, None
    return {"ok": res["record"], "timing_ms": ms}, res


def _compute(state: dict, job: dict) -> dict:
    return _guarded(
        _play_turn,
        state,
        job.get("effector"),
        job.get("dot"),
        job.get("action"),
        job.get("respin", False),
        job.get("style", "nearest"),
    )


def _moved(res: dict) -> bytes:
    return pubsub.moved_message(res["record"], game.public_state(res["state"]), None)


def _view(res: dict) -> bytes:
    record, state = res["record"], res["state"]
    index = record["player"]
    return pubsub.view_message(
        _move_view(
            record, decode(res["motion_blob"]), record["character"], index, state["players"][index]["q"]
        )
    )


def _publish(publisher, gid: str, message) -> None:
    try:
        publisher.publish(gid, message())
    except Exception:  # the move is recorded: a lost live message must not fail the turn
        logging.getLogger("twister.worker").exception("could not publish a move of %s", gid)


# -- the replica side -----------------------------------------------------------------------------
class Remote:
    """A replica's handle on the queue: send a turn, wait for its outcome, revoke it."""

    def __init__(self, broker_url: str, turn_timeout: float):
        import redis.asyncio as aioredis  # the scale extra: only a PostgreSQL/Redis deployment loads it

        self.celery = celery_app(broker_url, turn_timeout)
        # no read timeout: BLPOP waits as long as the turn may take (its own timeout)
        self.redis = aioredis.Redis.from_url(broker_url, socket_connect_timeout=5, socket_timeout=None)

    async def run(self, job: dict, timeout: float) -> dict | None:
        """The worker's outcome, or None when none came within `timeout` seconds."""
        job = dict(job, reply=REPLY + job["lease"])

        # in a thread: with Redis down, kombu's connection attempts would stall the event loop
        await asyncio.to_thread(self.celery.send_task, TASK, args=[job], task_id=job["lease"])
        got = await self.redis.blpop([job["reply"]], timeout=max(0.01, timeout))
        return None if got is None else json.loads(got[1])

    async def revoke(self, lease: str) -> None:
        """Stop a turn the requester gave up on (its process is killed if it computes it)."""

        await asyncio.to_thread(self.celery.control.revoke, lease, terminate=True, signal="SIGKILL")

    async def alive(self, worker: str) -> bool:
        """Whether the worker process `host:pid` (as a turn lease names it) has a fresh
        heartbeat."""
        return bool(await self.redis.exists(WORKER_KEY + worker))

    async def queue_depth(self) -> int:
        return int(await self.redis.llen(QUEUE))

    async def workers(self) -> int:
        """Worker processes whose heartbeat is fresh."""
        n = 0
        async for _ in self.redis.scan_iter(match=WORKER_KEY + "*", count=500):
            n += 1
        return n

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await self.redis.aclose()
