"""A replica whose PostgreSQL stops answering (the server's processes stopped with SIGSTOP: the
kernel still accepts connections and acknowledges what is sent, nothing replies, as in a network
partition). A request that needs the database gets 503 storage_error within the store's call
timeout, while /healthz (503, the database not ok), the pages and static files keep answering
at once: the event loop never waits for the database. Resumed, the replica goes on.
"""
from __future__ import annotations

import threading
import time

import httpx
import pytest

from server.backing import BackingPostgres

pytestmark = pytest.mark.skipif(BackingPostgres.missing() is not None,
                                reason=BackingPostgres.missing() or "")
pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")


def test_a_stopped_database_gets_503s_while_health_and_pages_answer_at_once(tmp_path):
    from server.process import LiveServer

    with BackingPostgres() as pg, LiveServer(pg.url, workers=1,
                                             log_path=tmp_path / "replica.log") as srv:
        g = httpx.post(f"{srv.url}/api/games", json={"seed": 1}, timeout=60).json()
        assert httpx.get(f"{srv.url}/api/games/{g['id']}").status_code == 200
        pg.pause()
        slow: dict = {}

        def needs_the_database(name, path):
            t0 = time.perf_counter()
            r = httpx.get(srv.url + path, timeout=30)
            slow[name] = (r, time.perf_counter() - t0)

        try:
            threads = [threading.Thread(target=needs_the_database, args=args) for args in (
                ("game", f"/api/games/{g['id']}"), ("moves", f"/api/games/{g['id']}/moves/0"),
                ("list", "/api/games"), ("page", f"/games/{g['id']}"))]
            for t in threads:
                t.start()
            time.sleep(0.2)   # the four are waiting on the database
            fast: dict[str, list[float]] = {"healthz": [], "index": [], "static": []}
            health = []
            while any(t.is_alive() for t in threads):
                for name, path in (("healthz", "/healthz"), ("index", "/"),
                                   ("static", "/static/style.css")):
                    t0 = time.perf_counter()
                    r = httpx.get(srv.url + path, timeout=30)
                    fast[name].append(time.perf_counter() - t0)
                    if name == "healthz":
                        health.append(r)
                    else:
                        assert r.status_code == 200
                time.sleep(0.05)
            for t in threads:
                t.join()
        finally:
            pg.resume()
        print("while the database was stopped: " + ", ".join(
            f"{name} max {1e3 * max(v, default=0):.0f} ms over {len(v)}"
            for name, v in fast.items()) +
            "; " + ", ".join(f"{name} {r.status_code} in {s:.1f} s"
                             for name, (r, s) in slow.items()))
        for name, (r, seconds) in slow.items():
            assert r.status_code == 503 and r.json()["error"] == "storage_error", (name, r.text)
            assert 4.0 < seconds < 9.0, (name, seconds)   # the call timeout (5 s), not forever
        assert len(fast["healthz"]) >= 10
        assert max(fast["index"]) < 1.0 and max(fast["static"]) < 1.0, fast
        assert max(fast["healthz"]) < 1.0 + 1.0, fast["healthz"]   # its database wait is 1 s
        body = health[-1].json()
        assert health[-1].status_code == 503 and body["database"]["ok"] is False, body

        # resumed: the connections it gave up on are replaced, the game is there
        deadline = time.time() + 30
        while (r := httpx.get(f"{srv.url}/api/games/{g['id']}", timeout=30)).status_code != 200:
            assert time.time() < deadline, r.text
            time.sleep(0.2)
        assert r.json()["state"]["turn"] == 0
        assert httpx.get(f"{srv.url}/healthz", timeout=30).status_code == 200
