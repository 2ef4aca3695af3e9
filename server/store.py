"""SQLite persistence of games and moves.

Every game and every move is written as it happens, one transaction per move (the new state
and the move record together), so a restart -- even after a kill -9 in the middle of a turn --
finds every game at its last completed turn. A turn that was computing is simply not recorded.
The "a turn is computing" lock lives in the server's memory, never here, so a crash cannot leave
a game locked. (server/store_pg.py, the PostgreSQL store that replicas share, keeps it in the
database instead, as a lease that expires.) `open_store` picks the store from the --db value.

Blobs are zlib-compressed JSON: Python's float repr round-trips exactly, so states and motions
come back bit for bit.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS games (
    id          TEXT PRIMARY KEY,
    token_hash  TEXT NOT NULL,
    players     TEXT NOT NULL,       -- JSON list of character names, for listings
    status      TEXT NOT NULL,
    turn        INTEGER NOT NULL,
    created     REAL NOT NULL,
    updated     REAL NOT NULL,
    state       BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS moves (
    game_id     TEXT NOT NULL REFERENCES games(id),
    turn        INTEGER NOT NULL,
    created     REAL NOT NULL,
    record      BLOB NOT NULL,       -- the move record without its motion
    motion      BLOB,                -- the motion (frames), NULL when the move has none
    PRIMARY KEY (game_id, turn)
);
CREATE TABLE IF NOT EXISTS meta (
    key         TEXT PRIMARY KEY,
    value       TEXT NOT NULL
);
"""


def _reason(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def encode(obj) -> bytes:
    return zlib.compress(json.dumps(obj, separators=(",", ":"), allow_nan=False).encode(), 6)


def decode(blob: bytes | None):
    if blob is None:
        return None
    return json.loads(zlib.decompress(blob))


class StorageError(Exception):
    """The database cannot be used: its one-line reason names the file and what is wrong."""


class DatabaseUnavailable(sqlite3.Error):
    """A server database (PostgreSQL, server/store_pg.py) failed. An sqlite3.Error so that every
    place the service turns a storage failure into 503 storage_error treats both alike."""


class StaleTurn(Exception):
    """The game moved on since the turn was started (another writer recorded it first)."""


@dataclass(frozen=True)
class GameRow:
    id: str
    token_hash: str
    players: list
    status: str
    turn: int
    created: float
    updated: float
    state: dict
    computing: dict | None = None  # the turn being computed (held in the database: PgStore)


def is_server_url(db: str) -> bool:
    return db.startswith(("postgresql://", "postgres://"))


def open_store(db: str):
    """Store for a file path, PgStore for a postgresql:// URL (psycopg imported only then)."""
    if is_server_url(db):
        from server.store_pg import PgStore  # needs psycopg, the scale extra

        return PgStore(db)
    return Store(db)


def game_summary(row) -> dict:
    """A game of the list: (id, players JSON, status, turn, created, updated) as a dict."""
    return {
        "id": row[0],
        "players": json.loads(row[1]),
        "status": row[2],
        "turn": row[3],
        "created": row[4],
        "updated": row[5],
    }


class Store:
    """One SQLite file; safe to call from several threads (one connection behind a lock)."""

    shared = False  # one server process owns the file: its turn lock may live in memory

    def __init__(self, path: str | Path):
        """Raises StorageError unless the file can be read and written and is a sound database."""
        self.path = str(path)
        self._lock = threading.Lock()
        try:
            if self.path != ":memory:":
                Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            self._open()
        except (sqlite3.Error, OSError) as exc:
            raise StorageError(f"cannot use the database {self.path}: {_reason(exc)}") from None

    def _open(self) -> None:
        db = self._db
        # A rollback journal, not WAL: WAL's index (the -shm file) is memory-mapped, and when that
        # file is truncated or its disk fills the next access is a SIGBUS that kills the server
        # with no log line. Without WAL nothing is mapped (mmap_size 0), every I/O failure is an
        # error SQLite returns: 503 storage_error. WAL's gain, readers during a write, is none
        # here: the server uses one connection behind a lock, one write per move.
        mode = db.execute("PRAGMA journal_mode=TRUNCATE").fetchone()[0]
        if mode != "truncate":
            raise sqlite3.OperationalError(f"cannot leave journal mode {mode}")
        db.execute("PRAGMA mmap_size=0")
        # FULL: a committed move survives even an OS crash; the cost is one fsync per move.
        db.execute("PRAGMA synchronous=FULL")
        db.execute("PRAGMA foreign_keys=ON")
        db.executescript(SCHEMA)
        check = db.execute("PRAGMA quick_check(1)").fetchone()[0]
        if check != "ok":
            raise sqlite3.DatabaseError(f"the database is corrupt ({check})")
        # a real write, so that a file we may read but not write is refused now, not mid-game
        db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('opened', ?)", (str(time.time()),))

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- games -----------------------------------------------------------------------------
    def create_game(self, game_id: str, token_hash: str, state: dict) -> None:
        now = time.time()
        players = [p["character"] for p in state["players"]]
        with self._lock:
            self._db.execute(
                "INSERT INTO games (id, token_hash, players, status, turn, created, updated, state)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    game_id,
                    token_hash,
                    json.dumps(players),
                    state["status"],
                    int(state["turn"]),
                    now,
                    now,
                    encode(state),
                ),
            )

    def get_game(self, game_id: str) -> GameRow | None:
        with self._lock:
            row = self._db.execute(
                "SELECT id, token_hash, players, status, turn, created, updated, state"
                " FROM games WHERE id = ?",
                (game_id,),
            ).fetchone()
        if row is None:
            return None
        return GameRow(row[0], row[1], json.loads(row[2]), row[3], row[4], row[5], row[6], decode(row[7]))

    def list_games(self, limit: int = 50, offset: int = 0) -> list[dict]:
        with self._lock:
            rows = self._db.execute(
                "SELECT id, players, status, turn, created, updated FROM games"
                " ORDER BY updated DESC, id LIMIT ? OFFSET ?",
                (limit, offset),
            ).fetchall()
        return [game_summary(r) for r in rows]

    def count_games(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM games").fetchone()[0]

    # -- moves -----------------------------------------------------------------------------
    def record_move(
        self, game_id: str, from_turn: int, new_state: dict, record: dict, motion_blob: bytes | None
    ) -> None:
        """Store a move (keyed by `record["turn"]`) and the state after it, atomically.

        Raises StaleTurn unless the stored game is still at `from_turn`, the turn count of the
        state the move was computed from (so a move is never recorded twice, nor over a newer
        one).
        """
        turn = int(record["turn"])
        now = time.time()
        with self._lock:
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            try:
                row = db.execute("SELECT turn FROM games WHERE id = ?", (game_id,)).fetchone()
                if row is None or row[0] != from_turn:
                    raise StaleTurn(
                        f"game {game_id} is at turn {None if row is None else row[0]}, not {from_turn}"
                    )
                db.execute(
                    "INSERT INTO moves (game_id, turn, created, record, motion) VALUES (?, ?, ?, ?, ?)",
                    (game_id, turn, now, encode(record), motion_blob),
                )
                db.execute(
                    "UPDATE games SET state = ?, status = ?, turn = ?, updated = ? WHERE id = ?",
                    (encode(new_state), new_state["status"], int(new_state["turn"]), now, game_id),
                )
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise

    def get_move(self, game_id: str, turn: int) -> dict | None:
        with self._lock:
            row = self._db.execute(
                "SELECT record FROM moves WHERE game_id = ? AND turn = ?", (game_id, turn)
            ).fetchone()
        return None if row is None else decode(row[0])

    def get_motion_blob(self, game_id: str, turn: int) -> tuple[bool, bytes | None]:
        """(move exists, compressed motion or None)."""
        with self._lock:
            row = self._db.execute(
                "SELECT motion FROM moves WHERE game_id = ? AND turn = ?", (game_id, turn)
            ).fetchone()
        return (False, None) if row is None else (True, row[0])

    def get_motion(self, game_id: str, turn: int) -> dict | None:
        return decode(self.get_motion_blob(game_id, turn)[1])

    def list_moves(self, game_id: str) -> list[dict]:
        with self._lock:
            rows = self._db.execute(
                "SELECT record FROM moves WHERE game_id = ? ORDER BY turn", (game_id,)
            ).fetchall()
        return [decode(r[0]) for r in rows]
