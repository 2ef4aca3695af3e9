"""SQLite store: atomic moves, exact round trips, durability across reopening."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from server.store import StaleTurn, Store, decode, encode
from tests.service.helpers import store_state


def _record(turn):
    return {"turn": turn, "player": turn % 2, "outcome": "moved", "timings_ms": {"total": 1.5}}


def test_encode_round_trips_floats_bit_for_bit():
    values = [math.pi, 1e-300, -0.0, 2.0 ** 60 + 1, 0.1 + 0.2]
    assert decode(encode({"v": values}))["v"] == values


def test_game_and_moves_survive_reopening_the_file(tmp_path):
    db = tmp_path / "g.sqlite"
    s = Store(db)
    s.create_game("g1", "hash", store_state(0))
    motion = {"rate": 50, "times": [0.0, 0.02], "q": [[1.0, 2.0], [3.0, 4.0]], "com": [[0, 0, 1]] * 2}
    s.record_move("g1", 0, store_state(1), _record(0), encode(motion))
    s.close()
    s2 = Store(db)
    row = s2.get_game("g1")
    assert row.state == store_state(1) and row.turn == 1 and row.token_hash == "hash"
    assert s2.get_move("g1", 0) == _record(0)
    assert s2.get_motion("g1", 0) == motion
    assert s2.get_move("g1", 1) is None
    assert s2.get_motion_blob("g1", 5) == (False, None)
    assert [g["id"] for g in s2.list_games()] == ["g1"]
    # a rollback journal, not WAL (header bytes 18-19: 1 rollback, 2 WAL), so no -shm file is
    # memory-mapped: a truncated one would SIGBUS the server (issue 12)
    assert db.read_bytes()[18:20] == b"\x01\x01"
    assert not Path(f"{db}-shm").exists() and not Path(f"{db}-wal").exists()
    s2.close()


def test_a_move_is_recorded_once_and_never_over_a_newer_turn(tmp_path):
    s = Store(tmp_path / "g.sqlite")
    s.create_game("g", "h", store_state(0))
    s.record_move("g", 0, store_state(1), _record(0), None)
    with pytest.raises(StaleTurn):
        s.record_move("g", 0, store_state(1), _record(0), None)
    with pytest.raises(StaleTurn):
        s.record_move("nope", 0, store_state(1), _record(0), None)
    assert s.get_game("g").turn == 1
    assert len(s.list_moves("g")) == 1


def test_a_failed_write_leaves_state_and_moves_unchanged(tmp_path):
    s = Store(tmp_path / "g.sqlite")
    s.create_game("g", "h", store_state(0))
    bad = _record(0) | {"validation": {"x": float("nan")}}   # JSON refuses NaN mid-transaction
    with pytest.raises(ValueError):
        s.record_move("g", 0, store_state(1), bad, None)
    assert s.get_game("g").state == store_state(0)
    assert s.list_moves("g") == []
    s.record_move("g", 0, store_state(1), _record(0), None)   # and the game goes on
    assert s.get_game("g").turn == 1
