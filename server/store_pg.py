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
server restarted is replaced on the next call; reads are retried once on the new connection,
writes never (their outcome is unknown; the caller retries, and the turn check makes that safe).
"""
from __future__ import annotations

import json
import threading

import psycopg

from server.store import DatabaseUnavailable, GameRow, StaleTurn, StorageError, decode, encode

MIGRATIONS = [
    (1, """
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
"""),
    (2, """
ALTER TABLE games ADD COLUMN lease_token TEXT;
ALTER TABLE games ADD COLUMN lease_until DOUBLE PRECISION;
ALTER TABLE games ADD COLUMN lease_info TEXT;
"""),
]
SCHEMA_VERSION = MIGRATIONS[-1][0]
MIGRATION_LOCK = 0x7477_6973   # advisory lock key held while migrating ("twis")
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
            raise StorageError(f"the database has schema version {found}, newer than this "
                               f"service's {SCHEMA_VERSION}")
        for version, sql in MIGRATIONS:
            if version > found:
                conn.execute(sql)
                conn.execute("INSERT INTO schema_version (version) VALUES (%s)", (version,))
    return found


class PgStore:
    """One PostgreSQL connection behind a lock (as Store: safe from several threads)."""

    shared = True   # other processes use the same games: the turn lock must be in the database

    def __init__(self, url: str, connect_timeout: float = 5.0):
        self.url = url
        self.path = url   # what messages name
        self._timeout = connect_timeout
        self._lock = threading.Lock()
        self._conn: psycopg.Connection | None = None
        try:
            self._connect()
            migrate(self._conn)
        except psycopg.Error as exc:
            raise StorageError(f"cannot use the database {self._safe_url()}: {_reason(exc)}") \
                from None

    def _safe_url(self) -> str:
        # never print a password that the URL may carry
        info = psycopg.conninfo.conninfo_to_dict(self.url)
        return f"postgresql://{info.get('user', '')}@{info.get('host', '')}:" \
               f"{info.get('port', '')}/{info.get('dbname', '')}"

    def _connect(self) -> None:
        self._conn = psycopg.connect(self.url, autocommit=True,
                                     connect_timeout=max(1, int(self._timeout)))

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()

    def _run(self, fn, retry: bool):
        """fn(conn) under the lock; a broken connection is replaced (and a read retried once)."""
        with self._lock:
            for attempt in (0, 1):
                try:
                    if self._conn is None or self._conn.closed or self._conn.broken:
                        self._connect()
                    return fn(self._conn)
                except psycopg.OperationalError as exc:
                    if attempt == 0 and retry and (self._conn is None or self._conn.broken
                                                   or self._conn.closed):
                        self._conn = None
                        continue
                    raise DatabaseUnavailable(f"{self._safe_url()}: {_reason(exc)}") from None
                except psycopg.Error as exc:
                    raise DatabaseUnavailable(f"{self._safe_url()}: {_reason(exc)}") from None

    def ping(self) -> None:
        self._run(lambda c: c.execute("SELECT 1").fetchone(), retry=True)

    def schema_version(self) -> int:
        return self._run(lambda c: c.execute("SELECT max(version) FROM schema_version")
                         .fetchone()[0], retry=True)

    # -- games -----------------------------------------------------------------------------
    def create_game(self, game_id: str, token_hash: str, state: dict) -> None:
        players = json.dumps([p["character"] for p in state["players"]])
        self._run(lambda c: c.execute(
            "INSERT INTO games (id, token_hash, players, status, turn, created, updated, state)"
            f" VALUES (%s, %s, %s, %s, %s, {NOW}, {NOW}, %s)",
            (game_id, token_hash, players, state["status"], int(state["turn"]), encode(state))),
            retry=False)

    def get_game(self, game_id: str) -> GameRow | None:
        row = self._run(lambda c: c.execute(
            "SELECT id, token_hash, players, status, turn, created, updated, state,"
            f" CASE WHEN lease_until > {NOW} THEN lease_info END"
            " FROM games WHERE id = %s", (game_id,)).fetchone(), retry=True)
        if row is None:
            return None
        return GameRow(row[0], row[1], json.loads(row[2]), row[3], row[4], row[5], row[6],
                       decode(row[7]), None if row[8] is None else json.loads(row[8]))

    def list_games(self, limit: int = 50, offset: int = 0) -> list[dict]:
        rows = self._run(lambda c: c.execute(
            "SELECT id, players, status, turn, created, updated FROM games"
            " ORDER BY updated DESC, id LIMIT %s OFFSET %s", (limit, offset)).fetchall(),
            retry=True)
        return [{"id": r[0], "players": json.loads(r[1]), "status": r[2], "turn": r[3],
                 "created": r[4], "updated": r[5]} for r in rows]

    def count_games(self) -> int:
        return self._run(lambda c: c.execute("SELECT count(*) FROM games").fetchone()[0],
                         retry=True)

    # -- the turn lock ---------------------------------------------------------------------
    def begin_turn(self, game_id: str, from_turn: int, token: str, info: dict,
                   seconds: float) -> bool:
        """Take the game's turn lock for `seconds` (false: another holds it, or the game is no
        longer at `from_turn` or playing)."""
        row = self._run(lambda c: c.execute(
            f"UPDATE games SET lease_token = %s, lease_until = {NOW} + %s, lease_info = %s"
            " WHERE id = %s AND turn = %s AND status = 'playing'"
            f" AND (lease_until IS NULL OR lease_until <= {NOW}) RETURNING 1",
            (token, seconds, json.dumps(info), game_id, from_turn)).fetchone(), retry=False)
        return row is not None

    def claim(self, game_id: str, token: str, info: dict) -> bool:
        """Whether `token` still holds a live lease; if so, add `info` (who computes) to it."""
        row = self._run(lambda c: c.execute(
            "UPDATE games SET lease_info = (coalesce(lease_info, '{}')::jsonb || %s::jsonb)::text"
            f" WHERE id = %s AND lease_token = %s AND lease_until > {NOW} RETURNING 1",
            (json.dumps(info), game_id, token)).fetchone(), retry=False)
        return row is not None

    def end_turn(self, game_id: str, token: str) -> bool:
        """Release the lock if `token` still holds it (false: it was lost or the move recorded)."""
        row = self._run(lambda c: c.execute(
            "UPDATE games SET lease_token = NULL, lease_until = NULL, lease_info = NULL"
            " WHERE id = %s AND lease_token = %s RETURNING 1", (game_id, token)).fetchone(),
            retry=False)
        return row is not None

    # -- moves -----------------------------------------------------------------------------
    def record_move(self, game_id: str, from_turn: int, new_state: dict, record: dict,
                    motion_blob: bytes | None, lease: str | None = None) -> None:
        """Store a move and the state after it atomically (see Store.record_move). With `lease`,
        only while that lease holds the game's turn lock, which the same transaction releases:
        a turn its requester gave up on (timeout) is never recorded after the answer."""
        turn = int(record["turn"])

        def write(c):
            with c.transaction():
                row = c.execute(f"SELECT turn, lease_token, lease_until > {NOW} FROM games"
                                " WHERE id = %s FOR UPDATE", (game_id,)).fetchone()
                if row is None or row[0] != from_turn:
                    raise StaleTurn(f"game {game_id} is at turn {None if row is None else row[0]},"
                                    f" not {from_turn}")
                if lease is not None and (row[1] != lease or not row[2]):
                    raise StaleTurn(f"the turn lock of game {game_id} was lost (timed out)")
                c.execute(f"INSERT INTO moves (game_id, turn, created, record, motion)"
                          f" VALUES (%s, %s, {NOW}, %s, %s)",
                          (game_id, turn, encode(record), motion_blob))
                c.execute(f"UPDATE games SET state = %s, status = %s, turn = %s, updated = {NOW},"
                          " lease_token = NULL, lease_until = NULL, lease_info = NULL"
                          " WHERE id = %s",
                          (encode(new_state), new_state["status"], int(new_state["turn"]),
                           game_id))
        self._run(write, retry=False)

    def get_move(self, game_id: str, turn: int) -> dict | None:
        row = self._run(lambda c: c.execute(
            "SELECT record FROM moves WHERE game_id = %s AND turn = %s", (game_id, turn))
            .fetchone(), retry=True)
        return None if row is None else decode(row[0])

    def get_motion_blob(self, game_id: str, turn: int) -> tuple[bool, bytes | None]:
        row = self._run(lambda c: c.execute(
            "SELECT motion FROM moves WHERE game_id = %s AND turn = %s", (game_id, turn))
            .fetchone(), retry=True)
        return (False, None) if row is None else (True, None if row[0] is None else bytes(row[0]))

    def get_motion(self, game_id: str, turn: int) -> dict | None:
        return decode(self.get_motion_blob(game_id, turn)[1])

    def list_moves(self, game_id: str) -> list[dict]:
        rows = self._run(lambda c: c.execute(
            "SELECT record FROM moves WHERE game_id = %s ORDER BY turn", (game_id,)).fetchall(),
            retry=True)
        return [decode(r[0]) for r in rows]
