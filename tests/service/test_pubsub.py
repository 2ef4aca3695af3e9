"""The live-stream wire (server/pubsub.py) and how a replica applies it to its channel; the
commands' refusals of a broker without a shared database. The streams across real replicas are
tested in test_cluster.py."""
from __future__ import annotations

import json

import pytest

from server import pubsub
from server.stream import Channel, Hub


def test_messages_round_trip_binary_parts_that_contain_newlines():
    parts = [b"a\nb", b"", b"\x00\n\n\xff" * 100]
    header, got = pubsub.unpack(pubsub.pack({"k": "x", "n": 1}, parts))
    assert header == {"k": "x", "n": 1} and got == parts


def test_a_moved_message_carries_the_record_the_state_and_the_whole_view():
    view = {"turn": 3, "player": 1, "rate": 50.0, "overlay": b"over\nlay",
            "frames": [bytes([k]) * (k + 1) for k in range(7)], "final": b"final"}
    header, parts = pubsub.unpack(pubsub.moved_message({"turn": 3}, {"turn": 4}, view))
    assert header["record"] == {"turn": 3} and header["state"] == {"turn": 4}
    assert pubsub.view_of(header, parts) == view
    no_view = pubsub.unpack(pubsub.moved_message({"turn": 3}, {"turn": 4}, None))
    assert pubsub.view_of(*no_view) is None


def test_applying_events_keeps_the_channel_as_a_late_joiner_must_see_it():
    ch = Channel("g")
    pubsub.apply(ch, *pubsub.unpack(pubsub.event_message("turn_started", turn=2, player=0)))
    assert ch.computing == {"turn": 2, "player": 0}
    pubsub.apply(ch, *pubsub.unpack(pubsub.event_message("turn_failed", turn=2, error="busy")))
    assert ch.computing is None
    ch.computing = {"turn": 2}
    kept = []
    pubsub.apply(ch, *pubsub.unpack(pubsub.moved_message({"turn": 2}, {"turn": 3, "x": [1.5]},
                                                         {"turn": 2, "player": 0, "rate": 50,
                                                          "overlay": b"o", "frames": [b"f"]})),
                 on_view=kept.append)
    assert ch.computing is None and ch.last_state == {"turn": 3, "x": [1.5]}
    assert kept and kept[0]["frames"] == [b"f"]
    assert ch.playback is None   # the scene was never built here: nothing to play it on


def test_a_malformed_live_message_is_dropped_not_raised():
    pytest.importorskip("redis", reason="redis is not installed (pip install -e '.[test]')")
    hub = Hub()
    hub.get("g")
    bus = pubsub.Bus("redis://127.0.0.1:1/0", hub)   # never connects: only _deliver is used
    for data in (b"not json", b'{"k": "moved"}\n', json.dumps({"k": "event"}).encode() + b"\n"):
        bus._deliver("g", data)
    bus._deliver("other", b"garbage")   # a game nobody watches here: ignored
    assert bus.received == 3


@pytest.mark.parametrize("argv, words", [
    (["serve", "--db", "x.sqlite", "--broker", "redis://127.0.0.1:1/0"], "needs a postgresql"),
    (["serve", "--db", "postgresql://u@127.0.0.1:1/d", "--broker", "http://x"], "redis://"),
    (["worker", "--db", "x.sqlite", "--broker", "redis://127.0.0.1:1/0"], "postgresql://"),
    (["worker", "--db", "postgresql://u@h/d", "--broker", "redis://h", "--concurrency", "0"],
     "--concurrency"),
])
def test_the_commands_refuse_a_broker_without_a_shared_database_with_one_line(argv, words):
    import subprocess
    import sys

    from server.process import ROOT

    p = subprocess.run([sys.executable, "-m", "server.cli", *argv], cwd=ROOT, timeout=60,
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_a_view_sent_after_its_move_is_kept_and_round_trips():
    view = {"turn": 1, "player": 0, "rate": 25.0, "overlay": b"o", "frames": [b"\n", b"x"]}
    header, parts = pubsub.unpack(pubsub.view_message(view))
    assert header["k"] == "view" and pubsub.view_of(header, parts) == view
    ch, kept = Channel("g"), []
    pubsub.apply(ch, header, parts, on_view=kept.append)
    assert kept == [view] and ch.last_state is None   # a view alone changes no state


def test_a_replay_message_plays_the_move_then_puts_the_player_back_where_it_stands():
    import asyncio

    view = {"turn": 1, "player": 0, "rate": 1000.0, "overlay": b"o", "frames": [b"f1", b"f2"]}

    async def main():
        ch = Channel("g")
        pubsub.apply(ch, *pubsub.unpack(pubsub.replay_message(view, b"now")))
        assert ch.playback is None   # no scene built here yet: nothing to play it on
        ch.ready.set()
        pubsub.apply(ch, *pubsub.unpack(pubsub.replay_message(view, b"now")))
        await ch.playback
        assert ch.overlay == b"o" and ch.poses[0] == b"now" and ch.messages == 2

    asyncio.run(main())
