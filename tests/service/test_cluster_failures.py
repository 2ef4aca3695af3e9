"""A replica whose Redis is unreachable: /healthz says so (503, broker not ok) and a move is
refused with 503 broker_error, its lease released and the game unchanged."""
from __future__ import annotations

import pytest

from server.backing import BackingPostgres, free_port

pytestmark = pytest.mark.skipif(BackingPostgres.missing() is not None,
                                reason=BackingPostgres.missing() or "")
pytest.importorskip("celery", reason="celery is not installed (pip install -e '.[test]')")
pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")


def test_an_unreachable_broker_is_reported_and_a_move_refused_leaving_the_game(tmp_path):
    from fastapi.testclient import TestClient

    from server.app import create_app

    dead = f"redis://127.0.0.1:{free_port()}/0"   # nothing listens there
    with BackingPostgres() as pg, TestClient(create_app(pg.url, 1, 30.0, broker=dead)) as c:
        health = c.get("/healthz")
        assert health.status_code == 503
        body = health.json()
        assert body["status"] == "degraded" and body["broker"]["ok"] is False
        assert body["database"] == {"kind": "postgresql", "ok": True}
        g = c.post("/api/games", json={"seed": 1}).json()
        r = c.post(f"/api/games/{g['id']}/moves", headers={"Authorization": f"Bearer {g['token']}"})
        assert r.status_code == 503 and r.json()["error"] == "broker_error", r.text
        after = c.get(f"/api/games/{g['id']}").json()
        assert after["state"]["turn"] == 0 and after["computing"] is None   # lease released
        assert c.get(f"/api/games/{g['id']}/moves").json()["moves"] == []
        assert 'twister_errors_total{kind="broker_error"} 1' in c.get("/metrics").text
