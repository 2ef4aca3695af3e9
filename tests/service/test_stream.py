"""The per-game WebSocket: a viewer gets the scene, then the frames of a move, then replays."""
from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest
from starlette.websockets import WebSocketDisconnect

from planner.characters import load_character
from server import scene
from tests.service.helpers import bearer, decoded, matrices


def _receive_until(ws, kind, limit=20000):
    """Messages up to and including the JSON event `kind`: (events, binary bundles)."""
    events, bundles = [], []
    for _ in range(limit):
        msg = ws.receive()
        if msg.get("text") is not None:
            ev = json.loads(msg["text"])
            events.append(ev)
            if ev["type"] == kind:
                return events, bundles
        elif msg.get("bytes") is not None:
            bundles.append((len(events), msg["bytes"]))
    raise AssertionError(f"no {kind} event")


def _fk(name, q):
    ch = load_character(name)
    data = ch.model.createData()
    pin.forwardKinematics(ch.model, data, np.asarray(q))
    return {f"{scene.player_path(0)}/{ch.model.names[j]}": data.oMi[j].homogeneous
            for j in range(1, ch.model.njoints)}


@pytest.fixture(scope="module")
def game(client):
    r = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 1})
    assert r.status_code == 201
    return r.json()


def test_unknown_game_stream_is_refused(client):
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect("/api/games/nope/stream") as ws:
            ws.receive_text()   # accepted, then closed with a code
    assert exc.value.code == 4404


def test_a_viewer_gets_the_scene_then_the_frames_of_a_move_then_a_replay(client, game):
    gid = game["id"]
    with client.websocket_connect(f"/api/games/{gid}/stream") as ws:
        events, bundles = _receive_until(ws, "scene")
        assert events[0]["type"] == "hello" and events[0]["state"] == game["state"]
        paths = {d["path"] for _, b in bundles for d in decoded(b)}
        assert "/twister/mat/base" in paths
        assert any(p.startswith("/twister/players/0/") for p in paths)
        assert any(p.startswith("/twister/players/1/") for p in paths)
        assert {f"/twister/mat/dots/{d['id']}" for d in game["state"]["mat"]["dots"]} <= paths

        r = client.post(f"/api/games/{gid}/moves", headers=bearer(game["token"]))
        assert r.status_code == 200
        record = r.json()
        motion = client.get(f"/api/games/{gid}/moves/0/motion").json()
        events, bundles = _receive_until(ws, "playback_done")
        kinds = [e["type"] for e in events]
        assert kinds.index("turn_started") < kinds.index("move") < kinds.index("playback")
        assert next(e for e in events if e["type"] == "move")["record"] == record
        start = kinds.index("playback")
        frames = [b for i, b in bundles if i == start + 1]
        # every frame once, in order (one viewer, nothing dropped), then the final pose
        assert len(frames) >= len(motion["q"])
        if not motion["q"]:
            pytest.skip(f"the engine played no motion on this turn ({record['outcome']})")
        for k in (0, len(motion["q"]) // 2, len(motion["q"]) - 1):
            got = matrices(frames[k])
            want = _fk("talos", motion["q"][k])
            assert got and all(np.allclose(got[p], want[p], atol=1e-9) for p in got)

        ws.send_text(json.dumps({"type": "replay", "turn": 0}))
        events, bundles = _receive_until(ws, "replay_done")
        pb = next(e for e in events if e["type"] == "playback")
        assert pb["replay"] is True and pb["frames"] == len(motion["q"])


def test_bad_stream_messages_get_an_error_event(client, game):
    with client.websocket_connect(f"/api/games/{game['id']}/stream") as ws:
        _receive_until(ws, "scene")
        ws.send_text("not json")
        assert _receive_until(ws, "error")[0][-1]["field"] == "type"
        ws.send_text(json.dumps({"type": "replay", "turn": "zero"}))
        assert _receive_until(ws, "error")[0][-1]["field"] == "turn"
        ws.send_text(json.dumps({"type": "replay", "turn": 999}))
        assert _receive_until(ws, "error")[0][-1]["field"] == "turn"


def test_frames_are_paced_on_an_absolute_clock_so_a_stall_is_caught_up_not_carried():
    """A move's frames go out on the motion's schedule from its first frame: a loop that stalls
    (here 200 ms inside one frame's send) delays the frames due meanwhile, and the following
    ones are on time again; paced by sleep(1 / rate) per frame every later frame would be late
    by the stall, and the delivered rate below the motion's."""
    import asyncio
    import statistics
    import time

    from server.stream import Channel

    class Recorder:   # a viewer that notes when each frame is queued for it
        closed = replaying = False
        pending_frames = 0

        def __init__(self):
            self.times: list[float] = []

        def put(self, kind, payload, token=None):
            if kind == "frame":
                self.times.append(time.monotonic())
                if len(self.times) == 10:
                    time.sleep(0.2)   # the event loop held: 10 frames' time

    rate, n = 50.0, 80

    async def main():
        ch = Channel("g")
        v = Recorder()
        ch.viewers.add(v)
        await ch.play({"turn": 0, "player": 0, "rate": rate, "overlay": b"o",
                       "frames": [b"f"] * n})
        return v.times

    times = asyncio.run(main())
    late = [t - times[0] - k / rate for k, t in enumerate(times)]
    assert len(times) == n and statistics.median(late[1:10]) < 0.05
    assert late[10] > 0.15                          # the stall itself
    assert statistics.median(late[-30:]) < 0.05, late[-30:]   # caught up, not carried
