"""Two API replicas and two Celery workers on a real PostgreSQL and a real Redis: a game created
on replica A is moved through replica B and watched on both; a worker SIGKILLed mid-turn; a
replica killed; the database restarted. No move is lost or recorded twice and the game goes on.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time

import httpx
import pytest

from server.backing import BackingPostgres, BackingRedis

_missing = BackingPostgres.missing() or BackingRedis.missing()
pytestmark = pytest.mark.skipif(_missing is not None, reason=_missing or "")
pytest.importorskip("celery", reason="celery is not installed (pip install -e '.[test]')")
pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")


class Viewer:
    """A WebSocket viewer in a thread: every JSON event and the number of binary bundles."""

    def __init__(self, base_url: str, game_id: str):
        from websockets.sync.client import connect

        self.ws = connect(base_url.replace("http", "ws", 1) + f"/api/games/{game_id}/stream",
                          max_size=None)
        self.events: list[dict] = []
        self.bundles = 0
        self.closed = False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            for msg in self.ws:
                if isinstance(msg, bytes):
                    self.bundles += 1
                else:
                    self.events.append(json.loads(msg))
        except Exception:
            pass
        self.closed = True

    def kinds(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["type"] == kind]

    def wait(self, pred, timeout: float = 60.0, what: str = "") -> None:
        deadline = time.time() + timeout
        while not pred():
            if time.time() > deadline:
                raise AssertionError(f"viewer: timed out waiting for {what}; got "
                                     f"{[e['type'] for e in self.events]}")
            time.sleep(0.05)

    def moved_turns(self) -> list[int]:
        return [e["record"]["turn"] for e in self.kinds("move")]


@contextlib.contextmanager
def running_cluster(logs, n_workers: int):
    """(PostgreSQL, workers, two replicas) on a real PostgreSQL and Redis, the replicas
    sending turns through Redis to `n_workers` Celery workers, every one up; stopped after."""
    from server.process import LiveServer, LiveWorker

    with BackingPostgres() as pg, BackingRedis() as redis:
        workers = [LiveWorker(pg.url, redis.url, 1, logs / f"worker{k}.log").start()
                   for k in range(n_workers)]
        replicas = [LiveServer(pg.url, workers=1, log_path=logs / f"replica{k}.log",
                               options=["--broker", redis.url, "--turn-timeout", "60"]).start()
                    for k in range(2)]
        try:
            deadline = time.time() + 120
            while httpx.get(replicas[0].url + "/healthz").json()["workers"]["alive"] < n_workers:
                assert time.time() < deadline, "the workers did not come up"
                time.sleep(0.2)
            yield pg, workers, replicas
        finally:
            for p in (*replicas, *workers):
                p.stop()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with running_cluster(tmp_path_factory.mktemp("cluster"), 2) as running:
        yield running


def _play(url: str, g: dict, **body):
    return httpx.post(f"{url}/api/games/{g['id']}/moves", json=body or None, timeout=90,
                      headers={"Authorization": f"Bearer {g['token']}"})


def _ok(r) -> dict:
    assert r.status_code == 200, r.text
    return r.json()


def test_two_replicas_two_workers_lose_and_duplicate_nothing_through_kills_and_restarts(cluster):
    pg, workers, (a, b) = cluster
    g = httpx.post(f"{a.url}/api/games", json={"seed": 1}, timeout=60).json()
    va, vb = Viewer(a.url, g["id"]), Viewer(b.url, g["id"])
    for v in (va, vb):
        v.wait(lambda v=v: v.kinds("scene"), what="the scene")
    answered: list[dict] = []     # every move a player was told was played

    # created on A, moved through B, seen live on both (the event and the frames)
    answered.append(_ok(_play(b.url, g)))
    frames = len(httpx.get(f"{a.url}/api/games/{g['id']}/moves/0/motion").json()["q"])
    for v in (va, vb):
        v.wait(lambda v=v: 0 in v.moved_turns(), what="move 0")
        if frames:
            v.wait(lambda v=v: v.kinds("playback_done"), what="the playback of move 0")
            assert v.bundles >= frames

    # the same turn asked of both replicas at once: one plays it, the other is refused
    turn = answered[-1]["turn"] + 1
    out: list = [None, None]
    ts = [threading.Thread(target=lambda k=k, u=u: out.__setitem__(k, _play(u, g, turn=turn)))
          for k, u in enumerate((a.url, b.url))]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    codes = sorted(r.status_code for r in out)
    assert codes == [200, 409], [r.text for r in out]
    assert {r.json()["error"] for r in out if r.status_code == 409} <= {"busy", "stale_turn"}
    answered += [r.json() for r in out if r.status_code == 200]

    # a worker process SIGKILLed mid-turn: the turn is computed again, recorded once
    box: dict = {}
    t = threading.Thread(target=lambda: box.setdefault("r", _play(b.url, g)))
    t.start()
    deadline = time.time() + 30
    while True:
        computing = httpx.get(f"{a.url}/api/games/{g['id']}").json()["computing"] or {}
        if "worker" in computing or not t.is_alive():
            break
        assert time.time() < deadline, "no worker claimed the turn"
        time.sleep(0.01)
    killed = "worker" in computing
    if killed:
        os.kill(int(computing["worker"].rsplit(":", 1)[1]), signal.SIGKILL)
    t.join()
    answered.append(_ok(box["r"]))
    assert killed, "the turn ended before its worker could be killed"

    # replica A killed: B's viewer still sees every move, B still plays
    seen_on_a = len(answered)
    va.wait(lambda: va.moved_turns() == list(range(seen_on_a)), what="every move on A")
    a.kill9()
    answered.append(_ok(_play(b.url, g)))

    # the database down: an honest 503, nothing recorded; restarted: the game goes on
    pg.stop()
    try:
        r = _play(b.url, g)
        assert r.status_code == 503 and r.json()["error"] == "storage_error", r.text
    finally:
        pg.start()
    answered.append(_ok(_play(b.url, g)))

    moves = httpx.get(f"{b.url}/api/games/{g['id']}/moves").json()["moves"]
    assert [m["turn"] for m in moves] == list(range(len(answered)))
    assert moves == answered      # what each player was told is what was recorded, once
    state = httpx.get(f"{b.url}/api/games/{g['id']}").json()
    assert state["state"]["turn"] == len(answered) and state["computing"] is None
    vb.wait(lambda: vb.moved_turns() == list(range(len(answered))), what="every move on B")
    # a late joiner on B gets the current scene: the state after the last move (B's channel
    # was kept current by the moves the workers published)
    late = Viewer(b.url, g["id"])
    late.wait(lambda: late.kinds("scene"), what="the late joiner's scene")
    assert late.kinds("hello")[0]["state"]["turn"] == len(answered)
    va.wait(lambda: va.closed, what="A's stream to end with A")
    assert va.moved_turns() == list(range(seen_on_a))
    # B's metrics count the turns B answered (all but A's share of the concurrent pair)
    metrics = httpx.get(f"{b.url}/metrics").text
    b_turns = len(answered) - (out[0].status_code == 200)
    assert f"twister_turns_total {b_turns}\n" in metrics, metrics
    assert "twister_queue_depth 0\n" in metrics
    assert 'twister_errors_total{kind="storage_error"}' in metrics   # the 503 while it was down
    health = httpx.get(f"{b.url}/healthz").json()
    assert health["database"]["ok"] and health["broker"]["ok"] and health["workers"]["alive"] >= 2


def test_a_turn_past_the_timeout_is_answered_504_revoked_and_never_recorded_later(cluster):
    from server.process import LiveServer

    pg, workers, (_a, b) = cluster
    redis_url = b.options[b.options.index("--broker") + 1]
    impatient = LiveServer(pg.url, workers=1, log_path=str(b.log_path) + ".impatient",
                           options=["--broker", redis_url, "--turn-timeout", "0.1"]).start()
    try:
        g = httpx.post(f"{impatient.url}/api/games", json={"seed": 2}, timeout=60).json()
        t0 = time.time()
        r = _play(impatient.url, g)
        assert r.status_code == 504 and r.json()["error"] == "turn_timeout", r.text
        assert time.time() - t0 < 5          # answered at the timeout, not at the turn's end
        time.sleep(8)                        # long enough for the turn to have been computed
        state = httpx.get(f"{b.url}/api/games/{g['id']}").json()
        assert state["state"]["turn"] == 0 and state["computing"] is None
        assert httpx.get(f"{b.url}/api/games/{g['id']}/moves").json()["moves"] == []
        record = _ok(_play(b.url, g))        # the game goes on through a patient replica
        assert httpx.get(f"{b.url}/api/games/{g['id']}/moves").json()["moves"] == [record]
    finally:
        impatient.stop()
