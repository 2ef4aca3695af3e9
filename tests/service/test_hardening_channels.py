"""Issue 12, defect 8: a game's live channel (its scene, some 60 kB) is freed when nobody watches
and no turn computes; the next viewer gets the scene built again. Memory measured with
tracemalloc in the server's process (the TestClient runs it in this one)."""
from __future__ import annotations

import gc
import json
import tracemalloc

from fastapi.testclient import TestClient

from server.app import create_app


def _watch(client, gid) -> list[dict]:
    events = []
    with client.websocket_connect(f"/api/games/{gid}/stream") as ws:
        while not events or events[-1]["type"] != "scene":
            msg = ws.receive()
            if msg.get("text"):
                events.append(json.loads(msg["text"]))
    return events


def test_games_watched_once_and_left_keep_no_memory(tmp_path):
    with TestClient(create_app(str(tmp_path / "c.sqlite"), turn_workers=1)) as client:
        ids = [client.post("/api/games", json={"seed": k}).json()["id"] for k in range(45)]
        for gid in ids[:5]:   # warm: caches of player meshes, first allocations
            _watch(client, gid)
        gc.collect()
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            for gid in ids[5:]:
                _watch(client, gid)
            client.get("/healthz")   # let the server finish closing the last stream
            gc.collect()
            per_game = (tracemalloc.get_traced_memory()[0] - before) / 40
        finally:
            tracemalloc.stop()
        print(f"memory kept per game watched once: {per_game / 1024:.1f} kB")
        assert per_game < 10 * 1024
        # watched again, a game's scene is built again, whole
        events = _watch(client, ids[0])
        assert events[0]["type"] == "hello" and events[0]["state"]["turn"] == 0
        assert client.get("/healthz").json()["viewers"] == 0
