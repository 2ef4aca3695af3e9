"""Issue 12, fairness: a default game's turns next to two games at the largest options the
default budgets allow take about as long as alone. Before the heavy games had their own niced
workers, the default game's every turn waited for a heavy turn to end, then shared a core with
the next one: on 2 cores its 8 turns took 3-5 times as long as alone.

Both sides are measured in the same test (the same seed plays the same moves), and the bound
is generous (1.2 measured) so that a machine loaded by others does not make it flaky."""
from __future__ import annotations

import threading
import time

import psutil
from fastapi.testclient import TestClient

from planner.game import engine as game
from server import budget
from server.app import create_app
from server.limits import Limits
from server.workers import Workers

HEAVY = {"motion_rate": 100, "speed": 1.0, "max_candidates": 6, "max_respins": 10}
SEED, TURNS = 42, 8     # default-game turns of 0.1-1.1 s each


def _moves(client, seed: int, turns: int) -> tuple[float, list[dict]]:
    g = client.post("/api/games", json={"seed": seed}).json()
    auth = {"Authorization": f"Bearer {g['token']}"}
    t0, records = time.perf_counter(), []
    for _ in range(turns):
        r = client.post(f"/api/games/{g['id']}/moves", headers=auth)
        assert r.status_code == 200, r.text
        records.append({k: v for k, v in r.json().items() if k != "timings_ms"})
        if client.get(f"/api/games/{g['id']}").json()["state"]["status"] != "playing":
            break
    return time.perf_counter() - t0, records


def _heavy(client, seed: int, stop: threading.Event, played: list) -> None:
    g = client.post("/api/games", json={"seed": seed, **HEAVY}).json()
    auth = {"Authorization": f"Bearer {g['token']}"}
    while not stop.is_set():
        r = client.post(f"/api/games/{g['id']}/moves", headers=auth)
        played.append(r.status_code)
        if r.status_code != 200 or client.get(
                f"/api/games/{g['id']}").json()["state"]["status"] != "playing":
            g = client.post("/api/games", json={"seed": seed + 100, **HEAVY}).json()
            auth = {"Authorization": f"Bearer {g['token']}"}


def test_a_default_games_turns_next_to_two_heavy_games_take_about_as_long_as_alone(tmp_path):
    with TestClient(create_app(str(tmp_path / "f.sqlite"), turn_workers=2)) as client:
        client.get("/api/characters")
        alone, r_alone = _moves(client, SEED, TURNS)
        stop, played = threading.Event(), []
        threads = [threading.Thread(target=_heavy, args=(client, 500 + k, stop, played))
                   for k in range(2)]
        for t in threads:
            t.start()
        try:
            deadline = time.time() + 30
            while client.get("/healthz").json()["computing"] < 2 and time.time() < deadline:
                time.sleep(0.02)
            crowded, r_crowded = _moves(client, SEED, len(r_alone))
        finally:
            stop.set()
            for t in threads:
                t.join(120)
    print(f"{len(r_alone)} default turns: {alone:.2f} s alone, {crowded:.2f} s next to two "
          f"heavy games ({crowded / alone:.2f}x; heavy moves {played})")
    assert r_crowded == r_alone, "the same seed played different moves"
    assert played and set(played) == {200}, played
    assert crowded / alone < 2.0


def test_heavy_games_are_computed_by_their_own_niced_workers(tmp_path):
    defaults = game.default_options()
    assert not budget.heavy({}, defaults)
    assert not budget.heavy({"motion_rate": 25, "max_candidates": 2}, defaults)
    assert budget.heavy(HEAVY, defaults)
    assert budget.heavy({"speed": 0.9}, defaults) and budget.heavy({"max_respins": 11}, defaults)

    before = {p.pid for p in psutil.Process().children()}
    w = Workers(2, preload=(), heavy_workers=1, heavy_nice=7)
    try:
        assert w.pool_for(defaults) is w.turns and w.pool_for({**defaults, **HEAVY}) is w.heavy
        w.warm()
        deadline = time.time() + 20    # a worker raises its niceness once it runs
        while True:
            nice = sorted(p.nice() for p in psutil.Process().children() if p.pid not in before
                          and "resource_tracker" not in " ".join(p.cmdline()))
            if nice == [0, 0, 0, 7] or time.time() > deadline:
                break
            time.sleep(0.05)
        assert nice == [0, 0, 0, 7]   # two turn workers, the views worker, one heavy worker
    finally:
        w.close()


def test_heavy_nice_and_heavy_workers_are_serve_options():
    import argparse

    from server import limits

    parser = argparse.ArgumentParser()
    limits.add_arguments(parser)
    chosen = limits.from_args(parser.parse_args([]))
    assert chosen.heavy_nice == 10 and chosen.heavy_workers is None
    chosen = limits.from_args(parser.parse_args(["--heavy-nice", "19", "--heavy-workers", "1"]))
    assert chosen == Limits(heavy_nice=19, heavy_workers=1)
    for bad in (["--heavy-nice", "0"], ["--heavy-nice", "20"], ["--heavy-workers", "0"]):
        try:
            limits.from_args(parser.parse_args(bad))
        except ValueError as exc:
            assert bad[0] in str(exc)
        else:
            raise AssertionError(f"{bad} accepted")
