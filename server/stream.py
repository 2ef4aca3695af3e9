"""Per-game live view: the viewers of a game, its current Meshcat scene, and move playback.

Each game has a `Channel`. A viewer (WebSocket) that joins gets the current scene -- mat,
both players' meshes at their current pose (or at the frame being played), the last move's
COM curve, transition points and regions -- then everything that follows. Binary WebSocket
messages are Meshcat bundles (server/meshcat_wire.py); text messages are JSON events for the
page (state, turn started, move, playback progress).

Frames are packed once per motion (in a worker) and the same bytes go to every viewer. Each
viewer has its own send queue and writer task, so a slow browser drops pose frames (a pose is
absolute: the next one repairs it) instead of holding back the others; the last frame of a
move is never dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from dataclasses import dataclass, field

MAX_PENDING_FRAMES = 25  # frames queued for one viewer beyond which its frames are dropped


@dataclass
class FrameStats:
    """Server time spent per streamed frame (producer side plus every viewer's send)."""

    frames: int = 0
    seconds: float = 0.0
    recent: deque = field(default_factory=lambda: deque(maxlen=5000))

    def add(self, seconds: float) -> None:
        self.frames += 1
        self.seconds += seconds
        self.recent.append(seconds)

    def summary(self) -> dict:
        r = sorted(self.recent)
        pick = (lambda q: 1e3 * r[min(len(r) - 1, int(q * len(r)))]) if r else (lambda q: None)
        return {
            "frames": self.frames,
            "mean_ms": 1e3 * self.seconds / self.frames if self.frames else None,
            "p50_ms": pick(0.5),
            "p99_ms": pick(0.99),
        }


STATS = FrameStats()


class Viewer:
    """One viewer's send queue. Its pending output (queued, or being sent) is counted in bytes;
    past `send_buffer` the viewer reads too slowly: its queue is emptied and its socket closed
    with 1008 and a reason (`drop`, server/connections.py, when served by `twister serve`)."""

    def __init__(self, websocket, send_buffer: int | None = None):
        self.ws = websocket
        self.queue: asyncio.Queue = asyncio.Queue()
        self.send_buffer = send_buffer
        self.pending_bytes = 0
        self.dropped_slow = False
        self.pending_frames = 0
        self.frames_sent = 0
        self.dropped = 0
        self.replaying = False
        self.replay: asyncio.Task | None = None  # this viewer's one replay, if any
        self.task: asyncio.Task | None = None
        self.closed = False

    def put(self, kind: str, payload, frame_token=None) -> None:
        if self.closed:
            return
        if kind == "frame":
            self.pending_frames += 1
        self.pending_bytes += len(payload)
        if self.send_buffer is not None and self.pending_bytes > self.send_buffer:
            return self.drop_slow()
        self.queue.put_nowait((kind, payload, frame_token))

    def drop_slow(self) -> None:
        """The viewer does not read: forget what it has not read and close it (1008)."""
        self.closed = self.dropped_slow = True
        while not self.queue.empty():
            self.queue.get_nowait()
        self.pending_bytes = self.pending_frames = 0
        if self.task is not None:
            self.task.cancel()
        reason = f"reading too slowly: more than {self.send_buffer} bytes waiting"
        drop = self.ws.scope.get("extensions", {}).get("twister.drop")
        if drop is not None:
            drop(1008, reason)  # past what the peer has not read, then abort
        else:
            asyncio.get_running_loop().create_task(self._close(reason))

    async def _close(self, reason: str) -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.ws.close(code=1008, reason=reason), 5)

    async def writer(self) -> None:
        try:
            while True:
                kind, payload, token = await self.queue.get()
                if kind == "close":
                    return
                t0 = time.perf_counter()
                if kind == "text":
                    await self.ws.send_text(payload)
                else:
                    await self.ws.send_bytes(payload)
                self.pending_bytes -= len(payload)
                if kind == "frame":
                    self.pending_frames -= 1
                    self.frames_sent += 1
                    if token is not None:
                        token[0] += time.perf_counter() - t0
        except Exception:  # the socket went away: the channel forgets this viewer
            self.closed = True


class Channel:
    """One game's scene and viewers."""

    def __init__(self, game_id: str, on_idle=lambda: None):
        self.game_id = game_id
        self.on_idle = on_idle  # called when the last viewer or playback ends
        self.joining = 0  # viewers waiting for the scene to be built
        self.scene_lock = asyncio.Lock()
        self.viewers: set[Viewer] = set()
        self.static: bytes = b""  # mat and camera
        self.players: dict[int, bytes] = {}  # meshes per player
        self.poses: dict[int, bytes] = {}  # current pose bundle per player
        self.overlay: bytes = b""  # last move's curve, points, regions
        self.last_state: dict | None = None
        self.computing: dict | None = None
        self.messages = 0  # live messages applied (server/pubsub.py)
        self.playing: dict | None = None  # {"turn", "frame", "frames"} while a move plays
        self.playback: asyncio.Task | None = None
        self.ready = asyncio.Event()  # the scene has been built once

    # -- viewers ---------------------------------------------------------------------------
    def join(self, websocket, send_buffer: int | None = None) -> Viewer:
        v = Viewer(websocket, send_buffer)
        v.task = asyncio.create_task(v.writer())
        self.viewers.add(v)
        self.send_scene(v)
        return v

    def leave(self, v: Viewer) -> None:
        self.viewers.discard(v)
        v.closed = True
        if v.replay is not None:
            v.replay.cancel()
        v.queue.put_nowait(("close", None, None))
        self.on_idle()

    def idle(self) -> bool:
        """Nobody watches, joins, computes or plays: the channel may be forgotten."""
        self.viewers = {v for v in self.viewers if not v.closed}
        playing = self.playback is not None and not self.playback.done()
        return not self.viewers and not self.joining and self.computing is None and not playing

    def send_scene(self, v: Viewer) -> None:
        v.put(
            "text",
            self._event("hello", state=self.last_state, computing=self.computing, playing=self.playing),
        )
        for blob in (self.static, *self.players.values(), *self.poses.values(), self.overlay):
            if blob:
                v.put("bytes", blob)
        v.put("text", self._event("scene", players=sorted(self.players)))

    def broadcast_event(self, kind: str, **data) -> None:
        msg = self._event(kind, **data)
        for v in list(self.viewers):
            if v.closed:
                self.viewers.discard(v)
            elif not v.replaying or kind != "playback":
                v.put("text", msg)

    def broadcast_bytes(self, blob: bytes) -> None:
        for v in list(self.viewers):
            v.put("bytes", blob)

    def _event(self, kind: str, **data) -> str:
        return json.dumps({"type": kind, "game": self.game_id, **data}, allow_nan=False)

    # -- scene -----------------------------------------------------------------------------
    def set_state(self, state: dict) -> None:
        self.last_state = state
        self.broadcast_event("state", state=state, computing=self.computing)

    def set_player(self, index: int, objects: bytes, pose: bytes) -> None:
        self.players[index] = objects
        self.poses[index] = pose
        self.broadcast_bytes(objects)
        self.broadcast_bytes(pose)

    def set_static(self, blob: bytes) -> None:
        self.static = blob
        self.broadcast_bytes(blob)

    # -- playback --------------------------------------------------------------------------
    def play(self, view: dict, final_pose: bytes | None = None) -> asyncio.Task:
        """Show a move's overlay and stream its frames to every viewer at the motion's rate."""
        if self.playback and not self.playback.done():
            self.playback.cancel()
        self.overlay = view["overlay"]
        self.broadcast_bytes(self.overlay)
        self.playback = asyncio.create_task(self._play(view, final_pose, None))
        self.playback.add_done_callback(lambda _t: self.on_idle())
        return self.playback

    def replay_to(self, v: Viewer, view: dict) -> asyncio.Task:
        """Play a past move to one viewer only, then put its scene back as it is now. A viewer
        has one replay at a time: a new one cancels the previous one."""
        if v.replay is not None:
            v.replay.cancel()
        v.replay = asyncio.create_task(self._replay(v, view))
        return v.replay

    async def _replay(self, v: Viewer, view: dict) -> None:
        v.replaying = True
        try:
            v.put("bytes", view["overlay"])
            await self._play(view, None, v)
        finally:
            v.replaying = False
            if not v.closed:
                for blob in (*self.poses.values(), self.overlay):
                    if blob:
                        v.put("bytes", blob)
                v.put("text", self._event("replay_done", turn=view["turn"]))

    async def _play(self, view: dict, final_pose: bytes | None, only: Viewer | None) -> None:
        frames, rate, player = view["frames"], view["rate"], view["player"]
        n = len(frames)
        loop = asyncio.get_running_loop()
        start_event = self._event(
            "playback", turn=view["turn"], player=player, frames=n, rate=rate, replay=only is not None
        )
        targets = (
            (lambda: [only]) if only is not None else (lambda: [v for v in self.viewers if not v.replaying])
        )
        for v in targets():
            v.put("text", start_event)
        if only is None:
            self.playing = {"turn": view["turn"], "frame": 0, "frames": n}
        t0 = loop.time()
        try:
            for k, frame in enumerate(frames):
                t_start = time.perf_counter()
                last = k == n - 1
                token = [0.0]
                for v in targets():
                    if v.closed:
                        continue
                    if v.pending_frames >= MAX_PENDING_FRAMES and not last:
                        v.dropped += 1
                        continue
                    v.put("frame", frame, token)
                if only is None:
                    self.poses[player] = frame
                    self.playing["frame"] = k + 1  # type: ignore[index]  # set while a move plays
                produced = time.perf_counter() - t_start
                await asyncio.sleep(max(0.0, t0 + (k + 1) / rate - loop.time()))
                STATS.add(produced + token[0])  # token: the sends of this frame, by now done
        finally:
            if only is None:
                self.playing = None
                if final_pose is not None:
                    self.poses[player] = final_pose
                    self.broadcast_bytes(final_pose)
                for v in targets():
                    v.put("text", self._event("playback_done", turn=view["turn"]))


class Hub:
    """Channels by game id, created on demand and forgotten when idle (a game nobody watches
    costs no memory here: its scene is built again when someone joins)."""

    def __init__(self, on_forget=lambda game_id: None):
        self.channels: dict[str, Channel] = {}
        self.on_forget = on_forget  # called with a game's id when its channel is forgotten

    def get(self, game_id: str) -> Channel:
        ch = self.channels.get(game_id)
        if ch is None:
            ch = self.channels[game_id] = Channel(game_id, lambda: self.release(game_id))
        return ch

    def release(self, game_id: str) -> None:
        ch = self.channels.get(game_id)
        if ch is not None and ch.idle():
            del self.channels[game_id]
            self.on_forget(game_id)

    def find(self, game_id: str) -> Channel | None:
        return self.channels.get(game_id)
