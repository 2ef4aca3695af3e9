"""A replica on PostgreSQL without a broker (`twister serve --db postgresql://...`): turns are
computed by its own processes, the turn lock is the database's, so a lease another replica holds
refuses the move (409 busy, naming who computes) until it is released."""
from __future__ import annotations

import pytest

from server.backing import BackingPostgres

pytestmark = pytest.mark.skipif(BackingPostgres.missing() is not None,
                                reason=BackingPostgres.missing() or "")
pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")


def _turns_total(client) -> int:
    # the counter is the process's (one replica per process in production; tests share it)
    line = next(x for x in client.get("/metrics").text.splitlines()
                if x.startswith("twister_turns_total "))
    return int(float(line.split()[1]))


def test_a_lease_held_by_another_replica_refuses_the_move_until_released():
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.store_pg import PgStore

    with BackingPostgres() as pg, TestClient(create_app(pg.url, 1, 60.0)) as c:
        g = c.post("/api/games", json={"seed": 1}).json()
        auth = {"Authorization": f"Bearer {g['token']}"}
        other = PgStore(pg.url)                       # what another replica would do
        assert other.begin_turn(g["id"], 0, "theirs", {"turn": 0, "replica": "B"}, 60)
        r = c.post(f"/api/games/{g['id']}/moves", headers=auth)
        assert r.status_code == 409 and r.json()["error"] == "busy", r.text
        assert c.get(f"/api/games/{g['id']}").json()["computing"] == {"turn": 0, "replica": "B"}
        assert other.end_turn(g["id"], "theirs")
        before = _turns_total(c)
        r = c.post(f"/api/games/{g['id']}/moves", headers=auth)
        assert r.status_code == 200, r.text
        record = r.json()
        assert c.get(f"/api/games/{g['id']}/moves").json()["moves"] == [record]
        row = other.get_game(g["id"])
        assert row.turn == 1 and row.computing is None   # recorded, and the lease released
        assert _turns_total(c) == before + 1
