"""Live streams across replicas: a game's events and move views go through Redis pub/sub.

With `--broker redis://...` nothing a viewer sees is sent straight to the local channel: the
process that has it (the replica that took the turn, or the Celery worker that computed and
recorded it) publishes it on the game's Redis channel `twister:game:<id>`, and every replica
with viewers of that game subscribes and applies it to its own channel (server/stream.py), so
a viewer on any replica sees every move live. A move's view (overlay, one Meshcat bundle per
frame, the final pose) is published once, whole; each replica paces its frames to its viewers
at the motion's rate, so Redis carries a move once per subscribed replica, not once per frame
per viewer. Late joiners get the current scene from their replica's channel, or from the
database when their replica had none (server/service.py: Service.ensure_scene).

Wire format (never pickle: anyone who can publish on Redis would run code in every replica):
a JSON header line, then the concatenated binary parts whose lengths the header lists.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from redis.asyncio.client import PubSub

log = logging.getLogger("twister.pubsub")

PREFIX = "twister:game:"


def channel_name(game_id: str) -> str:
    return PREFIX + game_id


def pack(header: dict, parts: Sequence[bytes] = ()) -> bytes:
    header = dict(header, parts=[len(p) for p in parts])
    return json.dumps(header, separators=(",", ":"), allow_nan=False).encode() + b"\n" + b"".join(parts)


def unpack(data: bytes) -> tuple[dict, list[bytes]]:
    head, _, body = data.partition(b"\n")
    header = json.loads(head)
    parts, at = [], 0
    for n in header.pop("parts", []):
        parts.append(body[at : at + n])
        at += n
    return header, parts


def event_message(kind: str, **data) -> bytes:
    return pack({"k": "event", "kind": kind, "data": data})


def moved_message(record: dict, public_state: dict, view: dict | None = None) -> bytes:
    """A recorded move: its record, the state after it and (optionally) its view."""
    return _with_view({"k": "moved", "record": record, "state": public_state}, view)


def view_message(view: dict) -> bytes:
    """A move's view alone (sent after its `moved` message, once built)."""
    return _with_view({"k": "view"}, view)


def replay_message(view: dict, final: bytes | None) -> bytes:
    """A past move replayed to every viewer of the game (POST .../replay); `final`: the pose
    the player is put back to after it (where it stands now)."""
    return _with_view({"k": "replay"}, dict(view, final=final or b""))


def _with_view(header: dict, view: dict | None) -> bytes:
    if view is None:
        return pack(header)
    frames = list(view["frames"])
    final = view.get("final") or b""
    header["view"] = {
        "turn": view["turn"],
        "player": view["player"],
        "rate": view["rate"],
        "frames": len(frames),
        "final": bool(final),
    }
    return pack(header, [view["overlay"], *frames, final])


def view_of(header: dict, parts: list[bytes]) -> dict | None:
    meta = header.get("view")
    if meta is None:
        return None
    n = meta["frames"]
    view = {
        "turn": meta["turn"],
        "player": meta["player"],
        "rate": meta["rate"],
        "overlay": parts[0],
        "frames": parts[1 : 1 + n],
    }
    if meta["final"]:
        view["final"] = parts[1 + n]
    return view


def apply(channel, header: dict, parts: list[bytes], on_view=None) -> None:
    """Show one published message to this replica's viewers of the game."""
    channel.messages += 1  # ensure_scene re-reads the game when one came while it read it
    if header["k"] == "replay":
        view = view_of(header, parts)
        if view is not None and channel.ready.is_set():
            channel.play(view, view.get("final"))
        return
    if header["k"] == "event":
        kind, data = header["kind"], header["data"]
        if kind == "turn_started":
            channel.computing = data
        elif kind == "turn_failed":
            channel.computing = None
        channel.broadcast_event(kind, **data)
        return
    if header["k"] == "moved":
        channel.computing = None
        channel.set_state(header["state"])
        channel.broadcast_event("move", record=header["record"])
    if header["k"] in ("moved", "view"):
        view = view_of(header, parts)
        if view is not None:
            if on_view is not None:
                on_view(view)
            if channel.ready.is_set():
                channel.play(view, view.get("final"))


class Publisher:
    """Synchronous publishing, for worker processes."""

    def __init__(self, url: str):
        import redis  # the scale extra: only a PostgreSQL/Redis deployment loads it

        self.redis = redis.Redis.from_url(url, socket_timeout=10, socket_connect_timeout=5)

    def watched(self, game_id: str) -> bool:
        """Does any replica subscribe to the game (so its view is worth building)?"""
        return self.redis.pubsub_numsub(channel_name(game_id))[0][1] > 0

    def publish(self, game_id: str, data: bytes) -> int:
        return self.redis.publish(channel_name(game_id), data)


class Bus:
    """A replica's side: publishes asynchronously and applies what it receives to its hub."""

    def __init__(self, url: str, hub, on_view=None, metrics=None):
        import redis.asyncio as aioredis  # the scale extra: only a PostgreSQL/Redis deployment loads it

        self.redis = aioredis.Redis.from_url(url, socket_connect_timeout=5)
        self.hub = hub
        self.on_view = on_view  # (game_id, view) -> None: keep a published view
        self.metrics = metrics
        self.subscribed: set[str] = set()
        self._pubsub: PubSub | None = None
        self._task: asyncio.Task | None = None
        self.connected = False
        self.received = 0

    async def publish(self, game_id: str, data: bytes) -> None:
        await self.redis.publish(channel_name(game_id), data)

    async def watch(self, game_id: str) -> None:
        """Subscribe to the game's channel (before its scene is read, so nothing is missed)."""
        if game_id in self.subscribed:
            return
        self.subscribed.add(game_id)
        if self._pubsub is not None:
            with contextlib.suppress(Exception):  # the listener resubscribes after a failure
                await self._pubsub.subscribe(channel_name(game_id))

    def start(self) -> None:
        self._task = asyncio.create_task(self._listen())

    async def close(self) -> None:
        if self._task:
            self._task.cancel()
            with contextlib.suppress(BaseException):
                await self._task
        with contextlib.suppress(Exception):
            await self.redis.aclose()

    async def _listen(self) -> None:
        while True:
            try:
                await self._session()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # Redis went away: reconnect and resubscribe
                self.connected = False
                log.warning("live stream subscription lost (%s); reconnecting", exc)
                await asyncio.sleep(0.5)

    async def _session(self) -> None:
        pubsub = self.redis.pubsub()
        # a channel of its own keeps the connection subscribed while no game is watched
        await pubsub.subscribe("twister:replica", *map(channel_name, self.subscribed))
        self._pubsub = pubsub
        self.connected = True
        try:
            while True:
                msg = await pubsub.get_message(ignore_subscribe_messages=True, timeout=1.0)
                if msg is None:
                    await self._forget_idle(pubsub)
                    continue
                self._deliver(msg["channel"].decode()[len(PREFIX) :], msg["data"])
        finally:
            self._pubsub = None
            with contextlib.suppress(Exception):
                await pubsub.aclose()

    def _deliver(self, game_id: str, data: bytes) -> None:
        channel = self.hub.find(game_id)
        if channel is None:
            return
        self.received += 1
        try:
            header, parts = unpack(data)
            on_view = (lambda v: self.on_view(game_id, v)) if self.on_view else None
            apply(channel, header, parts, on_view)
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            log.warning("dropped a malformed live message for game %s: %s", game_id, exc)

    async def _forget_idle(self, pubsub) -> None:
        """Unsubscribe from games nobody watches here any more (their channel was released)."""
        idle = [g for g in self.subscribed if self.hub.find(g) is None]
        if idle:
            self.subscribed.difference_update(idle)
            await pubsub.unsubscribe(*map(channel_name, idle))
