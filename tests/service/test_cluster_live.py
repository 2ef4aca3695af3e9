"""What a viewer sees across replicas beyond the moves themselves (test_cluster.py has those):
a replay posted to one replica plays on every replica's viewers. Two API replicas, one Celery
worker, a real PostgreSQL and a real Redis.
"""
from __future__ import annotations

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
