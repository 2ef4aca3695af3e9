"""PostgreSQL store against a real server: the SQLite store's semantics, the turn lock in the
database between two connections (two replicas), migrations, a restarted database."""
from __future__ import annotations

import threading

import pytest

from server.backing import BackingPostgres

pytestmark = pytest.mark.skipif(BackingPostgres.missing() is not None,
                                reason=BackingPostgres.missing() or "")

psycopg = pytest.importorskip("psycopg",
                              reason="psycopg is not installed (pip install -e '.[test]')")

from server.store import DatabaseUnavailable, StaleTurn, StorageError, encode  # noqa: E402
from server.store_pg import MIGRATIONS, SCHEMA_VERSION, PgStore  # noqa: E402
from tests.service.helpers import store_state  # noqa: E402


@pytest.fixture(scope="module")
def pg():
    with BackingPostgres() as server:
        yield server


@pytest.fixture
def url(pg):
    """A fresh database per test on the module's server."""
    import secrets

    name = "t" + secrets.token_hex(6)
    with psycopg.connect(pg.url, autocommit=True) as c:
        c.execute(f"CREATE DATABASE {name}")
    return pg.url.rsplit("/", 1)[0] + "/" + name


def _record(turn):
    return {"turn": turn, "player": turn % 2, "outcome": "moved"}


def test_games_and_moves_round_trip_exactly_and_survive_reconnecting(url):
    s = PgStore(url)
    s.create_game("g1", "hash", store_state(0))
    motion = {"rate": 50, "times": [0.0, 0.02], "q": [[1.0, 2.0], [3.0, 4.0]],
              "com": [[0, 0, 1]] * 2}
    s.record_move("g1", 0, store_state(1), _record(0), encode(motion))
    s.close()
    s2 = PgStore(url)
    row = s2.get_game("g1")
    assert row.state == store_state(1) and row.turn == 1 and row.token_hash == "hash"
    assert row.players == ["talos", "hyq"] and row.computing is None
    assert s2.get_move("g1", 0) == _record(0) and s2.get_motion("g1", 0) == motion
    assert s2.get_motion_blob("g1", 5) == (False, None) and s2.get_move("g1", 1) is None
    assert [g["id"] for g in s2.list_games()] == ["g1"] and s2.count_games() == 1
    assert s2.schema_version() == SCHEMA_VERSION


def test_a_move_is_recorded_once_and_never_over_a_newer_turn(url):
    s = PgStore(url)
    s.create_game("g", "h", store_state(0))
    s.record_move("g", 0, store_state(1), _record(0), None)
    with pytest.raises(StaleTurn):
        s.record_move("g", 0, store_state(1), _record(0), None)
    with pytest.raises(StaleTurn):
        s.record_move("nope", 0, store_state(1), _record(0), None)
    assert s.get_game("g").turn == 1 and s.list_moves("g") == [_record(0)]


def test_two_replicas_racing_for_a_turn_lock_only_one_gets_it(url):
    a, b = PgStore(url), PgStore(url)
    a.create_game("g", "h", store_state(0))
    won: list[str] = []
    barrier = threading.Barrier(16)

    def race(store, token):
        barrier.wait()
        if store.begin_turn("g", 0, token, {"turn": 0, "by": token}, 30):
            won.append(token)

    threads = [threading.Thread(target=race, args=((a, b)[k % 2], f"t{k}")) for k in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(won) == 1
    # the other replica sees who computes, and cannot record without the lease
    assert b.get_game("g").computing == {"turn": 0, "by": won[0]}
    with pytest.raises(StaleTurn):
        b.record_move("g", 0, store_state(1), _record(0), None, lease="not-the-lease")
    a.record_move("g", 0, store_state(1), _record(0), None, lease=won[0])
    row = b.get_game("g")
    assert row.turn == 1 and row.computing is None   # recording released the lock
    assert b.begin_turn("g", 1, "next", {"turn": 1}, 30)


def test_a_lock_is_refused_on_a_stale_or_finished_game_and_released_only_by_its_holder(url):
    s = PgStore(url)
    s.create_game("g", "h", store_state(2))
    s.create_game("f", "h", store_state(4, status="finished"))
    assert not s.begin_turn("g", 1, "x", {}, 30)      # the game is at turn 2
    assert not s.begin_turn("f", 4, "x", {}, 30)      # finished
    assert s.begin_turn("g", 2, "x", {}, 30)
    assert not s.end_turn("g", "y") and s.get_game("g").computing == {}
    assert s.claim("g", "x", {"worker": "w:1"}) and s.get_game("g").computing == {"worker": "w:1"}
    assert not s.claim("g", "y", {"worker": "w:2"})
    assert s.end_turn("g", "x") and s.get_game("g").computing is None
    assert not s.claim("g", "x", {})


def test_an_expired_lock_is_free_for_another_and_its_late_move_is_refused(url):
    s = PgStore(url)
    s.create_game("g", "h", store_state(0))
    assert s.begin_turn("g", 0, "slow", {}, 0.2)
    assert not s.begin_turn("g", 0, "other", {}, 30)
    import time

    time.sleep(0.4)
    assert s.get_game("g").computing is None          # expired: nobody computes
    with pytest.raises(StaleTurn):
        s.record_move("g", 0, store_state(1), _record(0), None, lease="slow")
    assert s.begin_turn("g", 0, "other", {}, 30)
    assert s.list_moves("g") == []


def test_a_version_1_database_is_migrated_keeping_its_games(url):
    with psycopg.connect(url, autocommit=True) as c:
        c.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
        c.execute(MIGRATIONS[0][1])
        c.execute("INSERT INTO schema_version VALUES (1)")
        c.execute("INSERT INTO games VALUES ('old', 'h', %s, 'playing', 0, 1, 1, %s)",
                  ('["talos", "hyq"]', encode(store_state(0))))
    s = PgStore(url)
    assert s.schema_version() == SCHEMA_VERSION == 2
    assert s.get_game("old").state == store_state(0)
    assert s.begin_turn("old", 0, "t", {}, 30)      # the lease columns exist now
    PgStore(url).close()                             # opening again migrates nothing twice
    with psycopg.connect(url) as c:
        assert [r[0] for r in c.execute("SELECT version FROM schema_version ORDER BY 1")] == [1, 2]


def test_a_newer_schema_or_an_unreachable_server_is_refused_with_one_line(url, pg):
    with psycopg.connect(url, autocommit=True) as c:
        c.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
        c.execute("INSERT INTO schema_version VALUES (99)")
    with pytest.raises(StorageError, match="schema version 99"):
        PgStore(url)
    from server.backing import free_port

    with pytest.raises(StorageError, match="cannot use the database"):
        PgStore(f"postgresql://twister:secret@127.0.0.1:{free_port()}/x", connect_timeout=1)


def test_a_restarted_database_fails_writes_while_down_then_the_store_goes_on(url, pg):
    s = PgStore(url)
    s.create_game("g", "h", store_state(0))
    pg.stop()
    try:
        with pytest.raises(DatabaseUnavailable):
            s.record_move("g", 0, store_state(1), _record(0), None)
        with pytest.raises(DatabaseUnavailable):
            s.get_game("g")
    finally:
        pg.start()
    assert s.get_game("g").turn == 0                 # nothing half-written
    s.record_move("g", 0, store_state(1), _record(0), None)
    assert s.get_game("g").turn == 1 and len(s.list_moves("g")) == 1
