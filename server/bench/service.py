"""Bench section `service`: one real `twister serve` process, measured from outside.

- `api.state.p99.single`: GET /api/games/{id} latency (99th percentile) while two turns compute
  (one process, SQLite: the issue-14 `api.state.p99` is measured on the cluster);
- `stream.frame`: server time per streamed frame (producing the frame and sending it to every
  viewer, as counted by the server: GET /api/stats), two viewers watching a replay;
- `service.moves_per_minute`: turns played per minute by one server for 4 concurrent
  scripted games (new games started as games end);
- then the issue-14 figures on PostgreSQL, Redis and Celery workers (server/bench/service_cluster.py).
"""

from __future__ import annotations

import json
import statistics
import tempfile
import threading
import time
from pathlib import Path

from websockets.sync.client import connect

from planner.bench import figure
from server.bench import service_cluster
from server.bench.sessions import run_sessions
from server.client import Client
from server.process import LiveServer

STATE_TARGET_MS = 50.0  # a page polling the state stays interactive
FRAME_TARGET_MS = 2.0  # the budget per frame, two characters
RATE_SECONDS = 60.0
GAMES = 4


def run():
    with tempfile.TemporaryDirectory(prefix="twister-bench-") as tmp:
        with LiveServer(Path(tmp) / "bench.sqlite", workers=2) as srv:
            client = Client(srv.url)
            _warm(client)
            yield from _state_latency(client)
            yield from _stream_frame(client, srv.url)
            yield from _moves_per_minute(client)

    yield from service_cluster.run()


def _warm(client) -> None:
    g = client.create_game(seed=0)
    try:
        client.play(g["id"], g["token"])
    except Exception:
        pass


def _state_latency(client):
    games = [client.create_game(seed=10 + k) for k in range(2)]
    samples: list[float] = []
    turns = 0
    deadline = time.time() + 40.0
    while len(samples) < 400 and time.time() < deadline:
        live = [g for g in games if client.game(g["id"])["state"]["status"] == "playing"]
        if len(live) < 2:
            games = [client.create_game(seed=100 + turns + k) for k in range(2)]
            continue
        threads = [threading.Thread(target=_quiet_play, args=(client, g)) for g in live]
        for t in threads:
            t.start()
        time.sleep(0.02)
        while any(t.is_alive() for t in threads):
            if sum(client.game(g["id"])["computing"] is not None for g in live) < 2:
                time.sleep(0.005)  # count only while both turns compute
                continue
            t0 = time.perf_counter()
            client.game(live[0]["id"])
            samples.append(1e3 * (time.perf_counter() - t0))
        for t in threads:
            t.join()
        turns += 2
    samples.sort()
    p99 = samples[min(len(samples) - 1, int(0.99 * len(samples)))] if samples else float("nan")
    yield figure(
        "api.state.p99.single",
        p99,
        "ms",
        baseline="interactive page budget",
        baseline_value=STATE_TARGET_MS,
        samples=len(samples),
        p50=statistics.median(samples) if samples else None,
        turns=turns,
    )


def _quiet_play(client, g) -> None:
    try:
        client.play(g["id"], g["token"])
    except Exception:
        pass


def _stream_frame(client, url: str):
    # a move with frames to replay
    found = None
    for seed in range(20, 40):
        g = client.create_game(seed=seed)
        for _ in range(6):
            if client.game(g["id"])["state"]["status"] != "playing":
                break
            try:
                rec = client.play(g["id"], g["token"])
            except Exception:
                break
            if client.motion(g["id"], rec["turn"])["q"]:
                found = (g, rec["turn"])
                break
        if found:
            break
    if not found:
        yield figure("stream.frame", float("nan"), "ms", note="no move with frames in 20 games")
        return
    g, turn = found
    ws_url = url.replace("http", "ws", 1) + f"/api/games/{g['id']}/stream"
    viewers = [connect(ws_url, max_size=None) for _ in range(2)]
    for v in viewers:
        _until(v, "scene")
    before = client.request("GET", "/api/stats")["stream"]
    client.request("POST", f"/api/games/{g['id']}/moves/{turn}/replay", token=g["token"])
    received = [0, 0]
    for k, v in enumerate(viewers):
        received[k] = _until(v, "playback_done")
        v.close()
    after = client.request("GET", "/api/stats")["stream"]
    frames = after["frames"] - before["frames"]
    mean = (
        after["mean_ms"]
        if before["frames"] == 0
        else ((after["mean_ms"] * after["frames"] - before["mean_ms"] * before["frames"]) / frames)
    )
    yield figure(
        "stream.frame",
        mean,
        "ms",
        baseline="issue budget (2 characters, 50 fps)",
        baseline_value=FRAME_TARGET_MS,
        frames=frames,
        viewers=len(viewers),
        p99_ms=after["p99_ms"],
        bundles_received=received,
    )


def _until(ws, kind: str) -> int:
    binaries = 0
    while True:
        msg = ws.recv(timeout=120)
        if isinstance(msg, bytes):
            binaries += 1
        elif json.loads(msg).get("type") == kind:
            return binaries


def _moves_per_minute(client):
    counts = [0] * GAMES
    errors = [0] * GAMES
    outcomes: dict[str, int] = {}
    lock = threading.Lock()
    stop = time.time() + RATE_SECONDS

    def session(k: int) -> None:
        seed = 1000 + 100 * k
        g = client.create_game(seed=seed)
        while time.time() < stop:
            st = client.game(g["id"])["state"]
            if st["status"] != "playing":
                seed += 1
                g = client.create_game(seed=seed)
                continue
            try:
                rec = client.play(g["id"], g["token"], turn=st["turn"])
            except Exception:  # counted, not fatal: the figure says how many turns failed
                errors[k] += 1
                seed += 1
                g = client.create_game(seed=seed)
                continue
            with lock:
                counts[k] += 1
                outcomes[rec["outcome"]] = outcomes.get(rec["outcome"], 0) + 1

    minutes = run_sessions(session, GAMES) / 60.0
    yield figure(
        "service.moves_per_minute",
        sum(counts) / minutes,
        "moves/min",
        games=GAMES,
        per_game=counts,
        outcomes=outcomes,
        errors=sum(errors),
    )
