"""Issue 12, defects 1 and 10: a viewer cannot flood the server, and every refusal on a game's
stream is a close code with a reason (real uvicorn, real WebSocket client)."""
from __future__ import annotations

import json
import threading
import time

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from tests.service.conftest import played_game


@pytest.fixture(scope="module")
def watched(live):
    g, frames = played_game(live.url)
    return live.url.replace("http", "ws", 1) + f"/api/games/{g['id']}/stream", frames


def _until(ws, kind, timeout=30):
    """(frames seen, events seen) up to and including the text event `kind`."""
    binaries, events = 0, []
    while True:
        msg = ws.recv(timeout=timeout)
        if isinstance(msg, bytes):
            binaries += 1
            continue
        events.append(json.loads(msg))
        if events[-1]["type"] == kind:
            return binaries, events


def _closed(ws, timeout=10):
    deadline = time.time() + timeout
    try:
        while time.time() < deadline:
            ws.recv(timeout=timeout)
    except ConnectionClosed as exc:
        return exc.rcvd
    raise AssertionError("the server did not close the stream")


def test_a_new_replay_cancels_the_viewers_previous_one(watched):
    url, frames = watched
    with connect(url, max_size=None) as ws:
        _until(ws, "scene")
        for _ in range(5):
            ws.send(json.dumps({"type": "replay", "turn": 0}))
        got, events = _until(ws, "replay_done")
        while True:   # then whatever else comes, until the stream is quiet
            try:
                msg = ws.recv(timeout=1.5)
            except TimeoutError:
                break
            if isinstance(msg, bytes):
                got += 1
            else:
                events.append(json.loads(msg))
    assert events[-1]["type"] == "replay_done"
    # one whole replay plus the scene each cancelled one puts back, not five replays
    assert got < frames + 4 * 10, (got, frames)


def test_a_flooding_viewer_is_closed_with_1008_and_healthz_stays_fast(live, watched):
    url, _frames = watched
    latencies, stop = [], threading.Event()

    def probe():
        with httpx.Client(base_url=live.url) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                assert c.get("/healthz").status_code == 200
                latencies.append(time.perf_counter() - t0)
                time.sleep(0.01)

    t = threading.Thread(target=probe)
    with connect(url, max_size=None) as ws:
        _until(ws, "scene")
        t.start()
        msg = json.dumps({"type": "replay", "turn": 0})
        try:
            for _ in range(10_000):
                ws.send(msg)
        except ConnectionClosed:
            pass
        close = _closed(ws)
    time.sleep(1.0)
    stop.set()
    t.join()
    assert close is not None and close.code == 1008 and "per second" in close.reason
    latencies.sort()
    p99 = latencies[int(0.99 * (len(latencies) - 1))]
    print(f"healthz.p99 during a 10,000-message replay flood: {1e3 * p99:.1f} ms "
          f"({len(latencies)} probes)")
    assert p99 < 0.25


def test_a_binary_frame_is_closed_with_1003_and_a_reason(watched, live):
    url, _frames = watched
    with connect(url, max_size=None) as ws:
        _until(ws, "scene")
        ws.send(b"\x00\x01")
        close = _closed(ws)
    assert close.code == 1003 and "binary" in close.reason
    assert "Traceback" not in open(live.log.name, errors="replace").read()


def test_an_unknown_games_stream_gets_close_code_4404_not_http_403(live):
    url = live.url.replace("http", "ws", 1) + "/api/games/nope/stream"
    try:
        with connect(url) as ws:
            close = _closed(ws)
    except InvalidStatus as exc:
        pytest.fail(f"HTTP {exc.response.status_code} instead of a close code")
    assert close.code == 4404 and close.reason == "unknown game"
