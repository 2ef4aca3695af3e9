"""Issue 12, defects 4 and 5: a timed-out turn's worker is killed and replaced at once; a dead
worker fails only the call it was computing, and an idle one that died is replaced unseen.
Worker processes are found and killed with psutil: they are children of this test process."""
from __future__ import annotations

import threading
import time

import psutil
from fastapi.testclient import TestClient

from server.app import create_app
from server.limits import Limits

HEAVY = {"motion_rate": 200, "speed": 0.25}   # a turn of 1-3 s of CPU
ROOMY = Limits(frame_budget=1000)              # a server that allows such turns


def _workers(before: set[int]) -> list[psutil.Process]:
    return [p for p in psutil.Process().children() if p.pid not in before and p.is_running()
            and p.status() != psutil.STATUS_ZOMBIE and "resource_tracker" not in " ".join(p.cmdline())]


def _busiest(procs, window=0.4):
    start = {p.pid: sum(p.cpu_times()[:2]) for p in procs}
    time.sleep(window)
    return sorted(procs, key=lambda p: start[p.pid] - sum(p.cpu_times()[:2]))


def _game(client, seed, **options):
    r = client.post("/api/games", json={"seed": seed, **options})
    assert r.status_code == 201, r.text
    g = r.json()
    return g["id"], {"Authorization": f"Bearer {g['token']}"}


def _start(tmp_path, **kw):
    before = {p.pid for p in psutil.Process().children()}
    client = TestClient(create_app(str(tmp_path / "w.sqlite"), limits=ROOMY, **kw))
    client.__enter__()
    client.get("/api/characters")   # both pools answered: every worker is up
    return client, before


def test_a_timed_out_turn_frees_its_worker_within_a_second(tmp_path):
    client, before = _start(tmp_path, turn_workers=1, turn_timeout=0.5)
    try:
        gid, auth = _game(client, 4, **HEAVY)
        old = _workers(before)
        r = client.post(f"/api/games/{gid}/moves", headers=auth)
        assert r.status_code == 504, r.text
        t504 = time.perf_counter()
        gone = []
        while time.perf_counter() - t504 < 1.0 and not gone:
            gone = [p for p in old if not p.is_running() or p.status() == psutil.STATUS_ZOMBIE]
            time.sleep(0.02)
        print(f"worker freed {time.perf_counter() - t504:.2f} s after the 504")
        assert len(gone) == 1, "the timed-out turn's worker still runs"
        assert len(_workers(before)) == len(old)   # replaced
        assert client.get("/healthz").json()["computing"] == 0
    finally:
        client.__exit__(None, None, None)


def test_a_worker_killed_mid_turn_fails_only_its_own_move(tmp_path):
    client, before = _start(tmp_path, turn_workers=2, turn_timeout=60)
    try:
        games = [_game(client, seed, **HEAVY) for seed in (4, 5)]
        results = {}

        def move(g):
            results[g[0]] = client.post(f"/api/games/{g[0]}/moves", headers=g[1]).status_code

        threads = [threading.Thread(target=move, args=(g,)) for g in games]
        for t in threads:
            t.start()
        deadline = time.time() + 20
        while client.get("/healthz").json()["computing"] < 2 and time.time() < deadline:
            time.sleep(0.02)
        victim = _busiest(_workers(before))[0]
        victim.kill()
        for t in threads:
            t.join(60)
        assert sorted(results.values()) == [200, 503], results
    finally:
        client.__exit__(None, None, None)


def test_idle_workers_that_died_are_replaced_without_an_error(tmp_path):
    client, before = _start(tmp_path, turn_workers=2, turn_timeout=60)
    try:
        gid, auth = _game(client, 4)
        for p in _workers(before):
            p.kill()
        time.sleep(0.5)
        assert client.post("/api/games", json={"seed": 6}).status_code == 201
        r = client.post(f"/api/games/{gid}/moves", headers=auth)
        assert r.status_code == 200, r.text
    finally:
        client.__exit__(None, None, None)
