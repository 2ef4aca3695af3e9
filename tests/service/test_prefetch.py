"""Next spins computed while the last move plays (server/prefetch.py): a spin takes the
prefetched result only for exactly the state it was computed from, and what it gives is
what the engine gives for that state."""

from __future__ import annotations

import asyncio
import copy
import json
import time

import pytest
from fastapi.testclient import TestClient

from planner.game import engine as game
from server.app import create_app
from server.limits import Limits
from server.prefetch import Prefetch
from tests.service.helpers import bearer


def _state(turn=0, seed=1):
    return {"turn": turn, "status": "playing", "rng": {"seed": seed}}


def _run(coro):
    return asyncio.run(coro)


def test_a_spin_takes_only_the_prefetch_of_its_own_state():
    async def main():
        calls = []

        async def run(state):
            calls.append(state["turn"])
            return {"for": copy.deepcopy(state)}

        p = Prefetch(run, delay=0.0)
        p.start("g", _state(3))
        await asyncio.sleep(0.01)
        assert p.take("g", _state(3, seed=2)) is None  # another state of the same turn
        p.start("g", _state(3))
        await asyncio.sleep(0.01)
        assert p.take("h", _state(3)) is None  # another game
        task = p.take("g", _state(3))
        assert task is not None and (await task)["for"] == _state(3)
        assert p.take("g", _state(3)) is None  # taken once
        assert calls == [3, 3] and p.stats["used"] == 1

    _run(main())


def test_a_prefetch_still_waiting_for_the_worker_is_dropped_not_waited_for():
    async def main():
        release = asyncio.Event()

        async def run(state):
            await release.wait()
            return state["turn"]

        p = Prefetch(run, delay=0.0)
        p.start("a", _state(1))
        await asyncio.sleep(0.01)  # a's spin holds the one worker
        p.start("b", _state(5))
        await asyncio.sleep(0.01)
        assert p.take("b", _state(5)) is None  # queued behind a: computing it afresh is sooner
        task = p.take("a", _state(1))
        release.set()
        assert task is not None and await task == 1

    _run(main())


def test_a_finished_game_or_a_disabled_prefetch_computes_nothing():
    async def main():
        calls = []

        async def run(state):
            calls.append(state)
            return None

        p = Prefetch(run, delay=0.0)
        p.start("g", {**_state(2), "status": "finished"})
        off = Prefetch(run, delay=0.0, enabled=False)
        off.start("g", _state(2))
        await asyncio.sleep(0.01)
        assert calls == [] and p.take("g", _state(2)) is None and off.take("g", _state(2)) is None

    _run(main())


def test_a_failed_prefetch_is_raised_to_whoever_takes_it():
    async def main():
        async def run(state):
            raise RuntimeError("worker lost")

        p = Prefetch(run, delay=0.0)
        p.start("g", _state(0))
        await asyncio.sleep(0.01)
        task = p.take("g", _state(0))
        with pytest.raises(RuntimeError):
            await task

    _run(main())


def _wait_prefetched(client, started: int, timeout=120.0):
    svc = client.app.state.service
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if svc.prefetch.stats["started"] >= started and svc.prefetch.settled():
            return
        time.sleep(0.05)
    raise AssertionError("the prefetch did not finish")


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    db = tmp_path_factory.mktemp("pf") / "p.sqlite"
    with TestClient(create_app(str(db), turn_workers=1)) as c:
        yield c


def _watching(client, gid):
    """A viewer on the game's stream, its scene received (the page's part)."""
    ws = client.websocket_connect(f"/api/games/{gid}/stream")
    ws.__enter__()
    while True:
        msg = ws.receive()
        if msg.get("text") and json.loads(msg["text"])["type"] == "scene":
            return ws


def test_a_watched_games_spin_is_served_from_the_prefetch_and_is_the_engines_turn(client):
    g = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 1}).json()
    state = game.new_game(("talos", "hyq"), 1, None)
    stats = client.app.state.service.prefetch.stats
    started = stats["started"]
    ws = _watching(client, g["id"])
    try:
        for turn in range(2):
            _wait_prefetched(client, started=started + turn + 1)
            used = stats["used"]
            r = client.post(f"/api/games/{g['id']}/moves", json={}, headers=bearer(g["token"]))
            assert r.status_code == 200, r.text
            assert stats["used"] == used + 1
            state, record = game.play_turn(state)
            served = client.get(f"/api/games/{g['id']}").json()["state"]
            assert served == json.loads(json.dumps(game.public_state(state)))
            body = r.json()
            keys = ("spin", "dot", "outcome")
            assert [body[k] for k in keys] == [record[k] for k in keys]
    finally:
        ws.__exit__(None, None, None)


def test_a_chosen_style_is_computed_at_the_request(client):
    g = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 2}).json()
    stats = client.app.state.service.prefetch.stats
    started = stats["started"]
    ws = _watching(client, g["id"])
    try:
        _wait_prefetched(client, started=started + 1)
        used = stats["used"]
        r = client.post(f"/api/games/{g['id']}/moves", json={"style": "groovy"}, headers=bearer(g["token"]))
        assert r.status_code == 200, r.text
        assert stats["used"] == used
    finally:
        ws.__exit__(None, None, None)
    state, record = game.play_turn(game.new_game(("talos", "hyq"), 2, None), style="groovy")
    served = client.get(f"/api/games/{g['id']}").json()["state"]
    assert served == json.loads(json.dumps(game.public_state(state)))
    assert r.json()["style"] == "groovy" == record["style"]


def test_a_game_nobody_watches_has_no_spin_computed_ahead(client):
    stats = client.app.state.service.prefetch.stats
    started = stats["started"]
    g = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 4}).json()
    r = client.post(f"/api/games/{g['id']}/moves", json={}, headers=bearer(g["token"]))
    assert r.status_code == 200, r.text
    assert stats["started"] == started
    # watched, then left: its next spin is dropped with its channel
    ws = _watching(client, g["id"])
    assert stats["started"] == started + 1
    prefetch = client.app.state.service.prefetch
    assert prefetch.holds(g["id"])
    dropped = stats["dropped"]
    ws.__exit__(None, None, None)
    client.get("/healthz")  # the server has seen the viewer leave
    # this game's spin is gone; the count may also take in an earlier test's game whose
    # viewer's leaving the server saw only now
    assert not prefetch.holds(g["id"]) and stats["dropped"] >= dropped + 1


def test_no_prefetch_when_the_option_is_off(tmp_path):
    with TestClient(create_app(str(tmp_path / "off.sqlite"), turn_workers=1, limits=Limits(prefetch=0))) as c:
        g = c.post("/api/games", json={"seed": 1}).json()
        r = c.post(f"/api/games/{g['id']}/moves", json={}, headers=bearer(g["token"]))
        assert r.status_code == 200, r.text
        stats = c.get("/api/stats").json()["prefetch"]
        assert stats == {"enabled": False, "started": 0, "used": 0, "dropped": 0}


def test_the_prefetch_worker_is_stopped_while_a_requested_turn_computes_unless_a_player_awaits_it():
    import subprocess

    import psutil

    proc = subprocess.Popen(["sleep", "60"])
    try:
        p = Prefetch(None, pids=lambda: [proc.pid], delay=0.0)

        def state():
            time.sleep(0.05)
            return psutil.Process(proc.pid).status()

        assert state() != psutil.STATUS_STOPPED
        with p.paused():
            assert state() == psutil.STATUS_STOPPED
            with p.paused():  # two requested turns at once
                pass
            assert state() == psutil.STATUS_STOPPED
            with p.awaited():  # a player waits for the spin it computes
                assert state() != psutil.STATUS_STOPPED
            assert state() == psutil.STATUS_STOPPED
        assert state() != psutil.STATUS_STOPPED
    finally:
        proc.kill()
        proc.wait()
