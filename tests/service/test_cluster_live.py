"""What a viewer sees across replicas beyond the moves themselves (test_cluster.py has those):
a replay posted to one replica plays on every replica's viewers, and a viewer that joins on a
replica with no other viewer of the game while a worker computes its turn is told so. Two API
replicas, one Celery worker, a real PostgreSQL and a real Redis.
"""
from __future__ import annotations

import os
import signal
import threading
import time

import httpx
import pytest

from server.backing import BackingPostgres, BackingRedis
from tests.service.conftest import played_game
from tests.service.test_cluster import Viewer

_missing = BackingPostgres.missing() or BackingRedis.missing()
pytestmark = pytest.mark.skipif(_missing is not None, reason=_missing or "")
pytest.importorskip("celery", reason="celery is not installed (pip install -e '.[test]')")
pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")


@pytest.fixture(scope="module")
def replicas(tmp_path_factory):
    from server.process import LiveServer, LiveWorker

    logs = tmp_path_factory.mktemp("cluster_live")
    with BackingPostgres() as pg, BackingRedis() as redis:
        worker = LiveWorker(pg.url, redis.url, 1, logs / "worker.log").start()
        servers = [LiveServer(pg.url, workers=1, log_path=logs / f"replica{k}.log",
                              options=["--broker", redis.url, "--turn-timeout", "60"]).start()
                   for k in range(2)]
        deadline = time.time() + 120
        while httpx.get(servers[0].url + "/healthz").json()["workers"]["alive"] < 1:
            assert time.time() < deadline, "the worker did not come up"
            time.sleep(0.2)
        try:
            yield servers
        finally:
            for p in (*servers, worker):
                p.stop()


def test_a_replay_posted_to_one_replica_plays_to_the_viewers_of_every_replica(replicas):
    a, b = replicas
    g, frames = played_game(a.url, seed=3)
    va, vb = Viewer(a.url, g["id"]), Viewer(b.url, g["id"])
    for v in (va, vb):
        v.wait(lambda v=v: v.kinds("scene"), what="the scene")
    before = {v: (v.bundles, len(v.kinds("playback_done"))) for v in (va, vb)}
    r = httpx.post(f"{a.url}/api/games/{g['id']}/moves/0/replay", timeout=60,
                   headers={"Authorization": f"Bearer {g['token']}"})
    assert r.status_code == 202, r.text
    assert r.json()["frames"] == frames
    for v in (va, vb):
        bundles, done = before[v]
        v.wait(lambda v=v, done=done: len(v.kinds("playback_done")) > done,
               what="the replay's playback to end")
        started = [e for e in v.kinds("playback") if e["turn"] == 0]
        assert started and started[-1]["frames"] == frames
        # the overlay, every frame, the pose put back after it
        assert v.bundles - bundles >= frames + 2, (v.bundles, bundles, frames)


def _worker_pid(base_url: str, game_id: str, thread: threading.Thread) -> int | None:
    """The pid of the worker process that claimed the game's turn (None: the turn ended)."""
    deadline = time.time() + 30
    while thread.is_alive():
        computing = httpx.get(f"{base_url}/api/games/{game_id}").json()["computing"] or {}
        if "worker" in computing:
            return int(computing["worker"].rsplit(":", 1)[1])
        assert time.time() < deadline, "no worker claimed the turn"
        time.sleep(0.01)
    return None


def test_a_viewer_joining_a_replica_without_viewers_mid_turn_is_told_a_turn_is_computing(
        replicas):
    a, b = replicas
    g = httpx.post(f"{a.url}/api/games", json={"seed": 4}, timeout=60).json()
    box: dict = {}
    t = threading.Thread(target=lambda: box.setdefault("r", httpx.post(
        f"{a.url}/api/games/{g['id']}/moves", timeout=90,
        headers={"Authorization": f"Bearer {g['token']}"})))
    t.start()
    pid = _worker_pid(b.url, g["id"], t)
    assert pid is not None, "the turn ended before its worker could be held"
    os.kill(pid, signal.SIGSTOP)     # the turn stays computing while the viewer joins
    try:
        late = Viewer(b.url, g["id"])     # B has no viewer of this game, and played nothing
        late.wait(lambda: late.kinds("scene"), what="the late joiner's scene")
    finally:
        os.kill(pid, signal.SIGCONT)
    hello = late.kinds("hello")[0]
    assert hello["state"]["turn"] == 0
    assert hello["computing"] is not None and hello["computing"]["turn"] == 0, hello
    t.join()
    assert box["r"].status_code == 200, box["r"].text
    # the turn's end reaches it too (through Redis), and a later joiner sees no turn computing
    late.wait(lambda: 0 in late.moved_turns(), what="the move")
    states = late.kinds("state")
    assert states and states[-1]["computing"] is None and states[-1]["state"]["turn"] == 1
    later = Viewer(b.url, g["id"])
    later.wait(lambda: later.kinds("scene"), what="the later joiner's scene")
    assert later.kinds("hello")[0]["computing"] is None
