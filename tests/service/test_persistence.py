"""A real server process: concurrent moves, restart, and kill -9 in the middle of a turn."""
from __future__ import annotations

import threading
import time

import httpx
import pytest

from server.process import LiveServer
from tests.service.helpers import bearer


def _new(url, seed=2):
    r = httpx.post(f"{url}/api/games", json={"players": ["talos", "hyq"], "seed": seed}, timeout=120)
    assert r.status_code == 201, r.text
    return r.json()


def test_two_moves_at_once_one_plays_the_other_gets_409_and_reads_go_on(tmp_path):
    with LiveServer(tmp_path / "t.sqlite") as srv:
        g = _new(srv.url)
        results = []

        def move():
            r = httpx.post(f"{srv.url}/api/games/{g['id']}/moves", headers=bearer(g["token"]),
                           timeout=120)
            results.append(r)

        threads = [threading.Thread(target=move) for _ in range(2)]
        for t in threads:
            t.start()
        # while the turn computes, the server answers reads
        reads = 0
        while any(t.is_alive() for t in threads):
            assert httpx.get(f"{srv.url}/api/games/{g['id']}", timeout=5).status_code == 200
            reads += 1
        for t in threads:
            t.join()
        assert sorted(r.status_code for r in results) == [200, 409]
        busy = next(r for r in results if r.status_code == 409).json()
        assert busy["error"] == "busy" and busy["field"] == "game"
        assert reads >= 1
        moves = httpx.get(f"{srv.url}/api/games/{g['id']}/moves").json()["moves"]
        assert len(moves) == 1


def test_games_and_moves_survive_a_restart_and_a_kill_mid_turn(tmp_path):
    db = tmp_path / "t.sqlite"
    with LiveServer(db) as srv:
        g = _new(srv.url)
        r = httpx.post(f"{srv.url}/api/games/{g['id']}/moves", headers=bearer(g["token"]), timeout=120)
        assert r.status_code == 200
        first = r.json()
        state1 = httpx.get(f"{srv.url}/api/games/{g['id']}").json()["state"]
        motion1 = httpx.get(f"{srv.url}/api/games/{g['id']}/moves/0/motion").json()
        other = _new(srv.url, seed=5)
    # clean restart: everything is there
    with LiveServer(db) as srv:
        assert httpx.get(f"{srv.url}/api/games/{g['id']}").json()["state"] == state1
        assert httpx.get(f"{srv.url}/api/games/{g['id']}/moves/0").json() == first
        assert httpx.get(f"{srv.url}/api/games/{g['id']}/moves/0/motion").json() == motion1
        # kill -9 while a turn of the other game computes
        started = threading.Event()

        def move():
            started.set()
            try:
                httpx.post(f"{srv.url}/api/games/{other['id']}/moves", headers=bearer(other["token"]),
                           timeout=120)
            except httpx.HTTPError:
                pass

        t = threading.Thread(target=move)
        t.start()
        started.wait()
        deadline = time.time() + 30
        while time.time() < deadline:
            if httpx.get(f"{srv.url}/api/games/{other['id']}").json()["computing"]:
                break
            time.sleep(0.01)
        else:
            pytest.fail("the turn never started computing")
        srv.kill9()
        t.join()
    with LiveServer(db) as srv:
        got = httpx.get(f"{srv.url}/api/games/{other['id']}").json()
        # the interrupted turn is simply not recorded, and the game is not locked
        assert got["state"] == other["state"] and got["computing"] is None
        assert httpx.get(f"{srv.url}/api/games/{g['id']}").json()["state"] == state1
        r = httpx.post(f"{srv.url}/api/games/{other['id']}/moves", headers=bearer(other["token"]),
                       timeout=120)
        assert r.status_code == 200 and r.json()["turn"] == 0
        if state1["status"] == "playing":
            r = httpx.post(f"{srv.url}/api/games/{g['id']}/moves", headers=bearer(g["token"]),
                           timeout=120)
            assert r.status_code == 200 and r.json()["turn"] == 1
