"""PostgreSQL persistence of games and moves: the same interface and semantics as server/store.py.

`twister serve --db postgresql://USER@HOST:PORT/DB` uses it. As with SQLite, a move and the state
after it are written in one transaction, and a move is recorded only over the turn it was
computed from. What SQLite cannot give and this adds: the per-game turn lock lives in the
database (columns lease_* of the game's row), so two replicas behind a load balancer never play
the same turn: taking the lock is one UPDATE that only succeeds while no live lease is held, and
PostgreSQL's row lock makes concurrent UPDATEs of one row take turns. A lease, not a session
advisory lock, because the turn may be recorded by another process (a Celery worker) than the one
that took it, and because a lease held by a replica that crashed simply expires (after the turn
timeout) instead of needing that connection to die. Lease times are the database's clock, never
a replica's, so skewed clocks cannot steal or extend a lease.

The schema is versioned (table schema_version) and migrated by whoever opens the database
first, under a transaction-scoped advisory lock, so replicas starting together migrate once.

Errors: every failure of the database reaches the service as store.DatabaseUnavailable (an
sqlite3.Error), so the service's existing handling answers 503 storage_error. A connection the
server restarted is replaced on the next call; reads are retried once on a new connection,
writes never (their outcome is unknown; the caller retries, and the turn check makes that safe).

A database that stops answering (a network partition, a stopped server: the kernel still accepts
and acknowledges, nobody replies) must not hold anything forever: connecting gives up after
`connect_timeout`, and a call on an open connection after `call_timeout` (a watchdog thread shuts
the connection's socket down, so libpq's wait returns and the connection is thrown away; the
call raises DatabaseUnavailable "no answer within ... s"). Connections are pooled (one per
thread using the store at a time, a few kept idle), and the service's event loop calls the store
through `call()`, in the store's own threads, so that while the database is unreachable the
replica's other requests (/healthz, pages, static files, games in its cache) still answer.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import os
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import psycopg

from server.store import DatabaseUnavailable, GameRow, StaleTurn, StorageError, decode, encode, game_summary

MIGRATIONS = [
    (
        1,
        """
CREATE TABLE games (
    id          TEXT PRIMARY KEY,
    token_hash  TEXT NOT NULL,
    players     TEXT NOT NULL,
    status      TEXT NOT NULL,
    turn        INTEGER NOT NULL,
    created     DOUBLE PRECISION NOT NULL,
    updated     DOUBLE PRECISION NOT NULL,
    state       BYTEA NOT NULL
);
CREATE TABLE moves (
    game_id     TEXT NOT NULL REFERENCES games(id),
    turn        INTEGER NOT NULL,
    created     DOUBLE PRECISION NOT NULL,
    record      BYTEA NOT NULL,
    motion      BYTEA,
    PRIMARY KEY (game_id, turn)
);
CREATE INDEX games_updated ON games (updated DESC, id);
""",
    ),
    (
        2,
        """
ALTER TABLE games ADD COLUMN lease_token TEXT;
ALTER TABLE games ADD COLUMN lease_until DOUBLE PRECISION;
ALTER TABLE games ADD COLUMN lease_info TEXT;
""",
    ),
]
SCHEMA_VERSION = MIGRATIONS[-1][0]
MIGRATION_LOCK = 0x7477_6973  # advisory lock key held while migrating ("twis")
NOW = "extract(epoch from clock_timestamp())"


def _reason(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def migrate(conn) -> int:
    """Bring the schema to SCHEMA_VERSION; returns the version found before."""
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (MIGRATION_LOCK,))
        conn.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
        row = conn.execute("SELECT max(version) FROM schema_version").fetchone()
        found = row[0] or 0
        if found > SCHEMA_VERSION:
            raise StorageError(
                f"the database has schema version {found}, newer than this service's {SCHEMA_VERSION}"
            )
        for version, sql in MIGRATIONS:
            if version > found:
                conn.execute(sql)
                conn.execute("INSERT INTO schema_version (version) VALUES (%s)", (version,))
    return found


def _abort(conn: psycopg.Connection) -> None:
    """Shut the connection's socket down from another thread: its blocked wait returns at once
    (the fd stays open: libpq closes it when the connection is thrown away)."""
    try:
        dup = socket.socket(fileno=os.dup(conn.pgconn.socket))
    except (OSError, psycopg.Error):
        return
    try:
        dup.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    finally:
        dup.close()


class _Watchdog:
    """One thread that aborts the connections of calls past their deadline."""

    def __init__(self):
        self._cv = threading.Condition()
        self._calls: dict[int, list] = {}  # key -> [deadline, connection, fired]
        self._next = 0
        self._thread: threading.Thread | None = None

    @contextlib.contextmanager
    def watch(self, conn: psycopg.Connection, seconds: float):
        entry = [time.monotonic() + seconds, conn, False]
        with self._cv:
            key, self._next = self._next, self._next + 1
            self._calls[key] = entry
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="twister-pg-watchdog", daemon=True)
                self._thread.start()
            self._cv.notify()
        try:
            yield entry
        finally:
            with self._cv:
                del self._calls[key]

    def _loop(self) -> None:
        with self._cv:
            while True:
                now = time.monotonic()
                pending = []
                for entry in self._calls.values():
                    if entry[2]:
                        continue
                    if entry[0] <= now:
                        entry[2] = True
                        _abort(entry[1])
                    else:
                        pending.append(entry[0])
                self._cv.wait(min(pending) - now if pending else None)


class PgStore:
    """PostgreSQL connections pooled for the threads that use the store (as Store: safe from
    several threads), each call bounded in time (see the module's docstring)."""

    shared = True  # other processes use the same games: the turn lock must be in the database
    IDLE = 4  # connections kept open between calls
    THREADS = 8  # threads of call(), the event loop's way in

    def __init__(self, url: str, connect_timeout: float = 5.0, call_timeout: float = 5.0):
        self.url = url
        self.path = url  # what messages name
        self._timeout = connect_timeout
        self.call_timeout = call_timeout
        self._lock = threading.Lock()  # guards the idle connections
        self._idle: list[psycopg.Connection] = []
        self._watchdog = _Watchdog()
        self._executor: ThreadPoolExecutor | None = None
        try:
            conn = self._connect()
            migrate(conn)
        except psycopg.Error as exc:
            raise StorageError(f"cannot use the database {self._safe_url()}: {_reason(exc)}") from None
        self._idle.append(conn)

    async def call(self, method: str, *args):
        """`self.method(*args)` from the event loop, in the store's own threads: the loop never
        waits for the database (each call is bounded: connect_timeout, call_timeout)."""
        if self._executor is None:
            self._executor = ThreadPoolExecutor(self.THREADS, thread_name_prefix="twister-pg")
        return await asyncio.get_running_loop().run_in_executor(
            self._executor, functools.partial(getattr(self, method), *args)
        )

    def _safe_url(self) -> str:
        # never print a password that the URL may carry
        info = psycopg.conninfo.conninfo_to_dict(self.url)
        return (
            f"postgresql://{info.get('user', '')}@{info.get('host', '')}:"
            f"{info.get('port', '')}/{info.get('dbname', '')}"
        )

    def _connect(self) -> psycopg.Connection:
        return psycopg.connect(self.url, autocommit=True, connect_timeout=max(1, int(self._timeout)))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            idle, self._idle = self._idle, []
        for conn in idle:
            conn.close()

    def _take(self) -> tuple[psycopg.Connection, bool]:
        """(a connection, whether it was already open)."""
        with self._lock:
            while self._idle:
                conn = self._idle.pop()
                if not (conn.closed or conn.broken):
                    return conn, True
        return self._connect(), False

    def _give(self, conn: psycopg.Connection, ok: bool) -> None:
        if ok and not (conn.closed or conn.broken):
            with self._lock:
                if len(self._idle) < self.IDLE:
                    self._idle.append(conn)
                    return
        else:  # the others were opened as long ago: a server restart broke them too
            with self._lock:
                stale, self._idle = self._idle, []
            for other in stale:
                other.close()
        conn.close()

    def _run(self, fn, retry: bool):
        """fn(conn) on a pooled connection, within call_timeout; a broken connection is thrown
        away (and a read retried once, on a new connection, when it was an old one that broke:
        its server may have restarted since)."""
        for attempt in (0, 1):
            try:
                conn, reused = self._take()
            except psycopg.Error as exc:
                raise DatabaseUnavailable(f"{self._safe_url()}: {_reason(exc)}") from None
            ok = False
            try:
                with self._watchdog.watch(conn, self.call_timeout) as entry:
                    try:
                        out = fn(conn)
                    except psycopg.Error as exc:
                        if entry[2]:
                            raise DatabaseUnavailable(
                                f"{self._safe_url()}: no answer within {self.call_timeout:g} s"
                            ) from None
                        if (
                            isinstance(exc, psycopg.OperationalError)
                            and attempt == 0
                            and retry
                            and reused
                            and (conn.broken or conn.closed)
                        ):
                            continue
                        raise DatabaseUnavailable(f"{self._safe_url()}: {_reason(exc)}") from None
                ok = not entry[2]  # past its deadline, the socket may be shut down
                return out
            finally:
                self._give(conn, ok or not (conn.broken or conn.closed or entry[2]))
        raise AssertionError("unreachable")

    def ping(self) -> None:
        self._run(lambda c: c.execute("SELECT 1").fetchone(), retry=True)

    def schema_version(self) -> int:
        return self._run(
            lambda c: c.execute("SELECT max(version) FROM schema_version").fetchone()[0], retry=True
        )

    # -- games -----------------------------------------------------------------------------
    def create_game(self, game_id: str, token_hash: str, state: dict) -> None:
        players = json.dumps([p["character"] for p in state["players"]])
        self._run(
            lambda c: c.execute(
                "INSERT INTO games (id, token_hash, players, status, turn, created, updated, state)"
                f" VALUES (%s, %s, %s, %s, %s, {NOW}, {NOW}, %s)",
                (game_id, token_hash, players, state["status"], int(state["turn"]), encode(state)),
            ),
            retry=False,
        )

    def get_game(self, game_id: str) -> GameRow | None:
        row = self._run(
            lambda c: c.execute(
                "SELECT id, token_hash, players, status, turn, created, updated, state,"
                f" CASE WHEN lease_until > {NOW} THEN lease_info END"
                " FROM games WHERE id = %s",
                (game_id,),
            ).fetchone(),
            retry=True,
        )
        if row is None:
            return None
        return GameRow(
            row[0],
            row[1],
            json.loads(row[2]),
            row[3],
            row[4],
            row[5],
            row[6],
            decode(row[7]),
            None if row[8] is None else json.loads(row[8]),
        )

    def list_games(self, limit: int = 50, offset: int = 0) -> list[dict]:
        rows = self._run(
            lambda c: c.execute(
                "SELECT id, players, status, turn, created, updated FROM games"
                " ORDER BY updated DESC, id LIMIT %s OFFSET %s",
                (limit, offset),
            ).fetchall(),
            retry=True,
        )
        return [game_summary(r) for r in rows]

    def count_games(self) -> int:
        return self._run(lambda c: c.execute("SELECT count(*) FROM games").fetchone()[0], retry=True)

    # -- the turn lock ---------------------------------------------------------------------
    def begin_turn(self, game_id: str, from_turn: int, token: str, info: dict, seconds: float) -> bool:
        """Take the game's turn lock for `seconds` (false: another holds it, or the game is no
        longer at `from_turn` or playing)."""
        row = self._run(
            lambda c: c.execute(
                f"UPDATE games SET lease_token = %s, lease_until = {NOW} + %s, lease_info = %s"
                " WHERE id = %s AND turn = %s AND status = 'playing'"
                f" AND (lease_until IS NULL OR lease_until <= {NOW}) RETURNING 1",
                (token, seconds, json.dumps(info), game_id, from_turn),
            ).fetchone(),
            retry=False,
        )
        return row is not None

    def claim(self, game_id: str, token: str, info: dict) -> bool:
        """Whether `token` still holds a live lease; if so, add `info` (who computes) to it."""
        row = self._run(
            lambda c: c.execute(
                "UPDATE games SET lease_info = (coalesce(lease_info, '{}')::jsonb || %s::jsonb)::text"
                f" WHERE id = %s AND lease_token = %s AND lease_until > {NOW} RETURNING 1",
                (json.dumps(info), game_id, token),
            ).fetchone(),
            retry=False,
        )
        return row is not None

    def end_turn(self, game_id: str, token: str) -> bool:
        """Release the lock if `token` still holds it (false: it was lost or the move recorded)."""
        row = self._run(
            lambda c: c.execute(
                "UPDATE games SET lease_token = NULL, lease_until = NULL, lease_info = NULL"
                " WHERE id = %s AND lease_token = %s RETURNING 1",
                (game_id, token),
            ).fetchone(),
            retry=False,
        )
        return row is not None

    # -- moves -----------------------------------------------------------------------------
    def record_move(
        self,
        game_id: str,
        from_turn: int,
        new_state: dict,
        record: dict,
        motion_blob: bytes | None,
        lease: str | None = None,
    ) -> None:
        """Store a move and the state after it atomically (see Store.record_move). With `lease`,
        only while that lease holds the game's turn lock, which the same transaction releases:
        a turn its requester gave up on (timeout) is never recorded after the answer."""
        turn = int(record["turn"])

        def write(c):
            with c.transaction():
                row = c.execute(
                    f"SELECT turn, lease_token, lease_until > {NOW} FROM games WHERE id = %s FOR UPDATE",
                    (game_id,),
                ).fetchone()
                if row is None or row[0] != from_turn:
                    raise StaleTurn(
                        f"game {game_id} is at turn {None if row is None else row[0]}, not {from_turn}"
                    )
                if lease is not None and (row[1] != lease or not row[2]):
                    raise StaleTurn(f"the turn lock of game {game_id} was lost (timed out)")
                c.execute(
                    f"INSERT INTO moves (game_id, turn, created, record, motion)"
                    f" VALUES (%s, %s, {NOW}, %s, %s)",
                    (game_id, turn, encode(record), motion_blob),
                )
                c.execute(
                    f"UPDATE games SET state = %s, status = %s, turn = %s, updated = {NOW},"
                    " lease_token = NULL, lease_until = NULL, lease_info = NULL"
                    " WHERE id = %s",
                    (encode(new_state), new_state["status"], int(new_state["turn"]), game_id),
                )

        self._run(write, retry=False)

    def get_move(self, game_id: str, turn: int) -> dict | None:
        row = self._run(
            lambda c: c.execute(
                "SELECT record FROM moves WHERE game_id = %s AND turn = %s", (game_id, turn)
            ).fetchone(),
            retry=True,
        )
        return None if row is None else decode(row[0])

    def get_motion_blob(self, game_id: str, turn: int) -> tuple[bool, bytes | None]:
        row = self._run(
            lambda c: c.execute(
                "SELECT motion FROM moves WHERE game_id = %s AND turn = %s", (game_id, turn)
            ).fetchone(),
            retry=True,
        )
        return (False, None) if row is None else (True, None if row[0] is None else bytes(row[0]))

    def get_motion(self, game_id: str, turn: int) -> dict | None:
        return decode(self.get_motion_blob(game_id, turn)[1])

    def list_moves(self, game_id: str) -> list[dict]:
        rows = self._run(
            lambda c: c.execute(
                "SELECT record FROM moves WHERE game_id = %s ORDER BY turn", (game_id,)
            ).fetchall(),
            retry=True,
        )
        return [decode(r[0]) for r in rows]
