"""What a viewer sees across replicas beyond the moves themselves (test_cluster.py has those):
a replay posted to one replica plays on every replica's viewers, and a viewer that joins on a
replica with no other viewer of the game while a worker computes its turn is told so. Two API
replicas, one Celery worker, a real PostgreSQL and a real Redis. And what a player gets when a
worker's whole process tree is SIGKILLed mid-turn (a Redis of its own: its queue, one worker).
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
from tests.service.test_cluster import Viewer, running_cluster

_missing = BackingPostgres.missing() or BackingRedis.missing()
pytestmark = pytest.mark.skipif(_missing is not None, reason=_missing or "")
pytest.importorskip("celery", reason="celery is not installed (pip install -e '.[test]')")
pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")


@pytest.fixture(scope="module")
def replicas(tmp_path_factory):
    with running_cluster(tmp_path_factory.mktemp("cluster_live"), 1) as (pg, _workers, servers):
        yield pg, servers


def test_a_replay_posted_to_one_replica_plays_to_the_viewers_of_every_replica(replicas):
    _pg, (a, b) = replicas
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
    _pg, (a, b) = replicas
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


def _heartbeats(redis_url: str) -> set[str]:
    import redis

    from server.broker import WORKER_KEY

    r = redis.Redis.from_url(redis_url)
    return {k.decode()[len(WORKER_KEY):] for k in r.scan_iter(WORKER_KEY + "*")}


def test_a_worker_whose_whole_process_tree_is_killed_mid_turn_is_answered_503_and_nothing_lost(
        replicas, tmp_path):
    import json

    import redis

    from server.process import LiveServer, LiveWorker

    pg, _replicas = replicas
    timeout = 60.0
    with BackingRedis() as rd:
        first = LiveWorker(pg.url, rd.url, 1, tmp_path / "first.log").start()
        srv = LiveServer(pg.url, workers=1, log_path=tmp_path / "replica.log",
                         options=["--broker", rd.url, "--turn-timeout", str(timeout)]).start()
        second = None
        try:
            deadline = time.time() + 120
            while not _heartbeats(rd.url):
                assert time.time() < deadline, "the worker did not come up"
                time.sleep(0.2)
            g = httpx.post(f"{srv.url}/api/games", json={"seed": 5}, timeout=60).json()
            auth = {"Authorization": f"Bearer {g['token']}"}
            box: dict = {}

            def play():
                t0 = time.time()
                box["r"] = httpx.post(f"{srv.url}/api/games/{g['id']}/moves", headers=auth,
                                      timeout=timeout + 30)
                box["s"] = time.time() - t0

            t = threading.Thread(target=play)
            t.start()
            pid = _worker_pid(srv.url, g["id"], t)
            assert pid is not None, "the turn ended before its worker could be killed"
            assert pid in first.children()
            os.killpg(first.proc.pid, signal.SIGKILL)   # the Celery main process and its pool
            first.proc.wait(10)
            killed = time.time()
            t.join(timeout + 30)
            answered = time.time()
            assert not t.is_alive(), "the player's request hung"
            r = box["r"]
            assert r.status_code == 503, r.text        # not the turn timeout's 504
            body = r.json()
            assert body["error"] == "worker_lost" and "stopped" in body["message"], body
            assert r.headers["Retry-After"] == "1"
            assert time.time() - killed < 30 and box["s"] < timeout, box["s"]
            game = httpx.get(f"{srv.url}/api/games/{g['id']}").json()
            assert game["state"]["turn"] == 0 and game["computing"] is None   # lease released
            assert httpx.get(f"{srv.url}/api/games/{g['id']}/moves").json()["moves"] == []

            # a worker back (its visibility timeout 10 + 30 s): the game goes on
            second = LiveWorker(pg.url, rd.url, 1, tmp_path / "second.log",
                                options=["--turn-timeout", "10"]).start()
            deadline = time.time() + 120
            while not {k.rsplit(":", 1)[1] for k in _heartbeats(rd.url)} & \
                    {str(c) for c in second.children()}:
                assert time.time() < deadline, "the second worker did not come up"
                time.sleep(0.2)
            r = httpx.post(f"{srv.url}/api/games/{g['id']}/moves", headers=auth, timeout=90)
            assert r.status_code == 200, r.text
            record = r.json()
            assert record["turn"] == 0

            # the dead worker's task, redelivered from Redis's unacknowledged set once older than
            # the visibility timeout, records nothing: it finds its turn played by another (or,
            # redelivered before that, its lease released). Its outcome is the one reply left.
            red = redis.Redis.from_url(rd.url)
            replies: list = []
            until = killed + 40 + 40
            while not replies:
                assert time.time() < until, "the dead worker's task was never redelivered"
                replies = [json.loads(item) for key in red.scan_iter("twister:reply:*")
                           for item in red.lrange(key, 0, -1)]
                time.sleep(0.5)
            assert len(replies) == 1, replies
            print(f"worker tree SIGKILLed mid-turn: the player's request answered 503 after "
                  f"{box['s']:.1f} s ({answered - killed:.1f} s after the kill); the dead "
                  f"worker's task redelivered and answered {sorted(replies[0])} "
                  f"{time.time() - killed:.0f} s after the kill")
            assert replies[0] == {"ok": record, "redelivered": True} or "lost" in replies[0]
            assert red.hlen("unacked") == 0
            moves = httpx.get(f"{srv.url}/api/games/{g['id']}/moves").json()["moves"]
            assert moves == [record]
            game = httpx.get(f"{srv.url}/api/games/{g['id']}").json()
            assert game["state"]["turn"] == 1 and game["computing"] is None
        finally:
            for p in (srv, first, second):
                if p is not None:
                    p.stop()
