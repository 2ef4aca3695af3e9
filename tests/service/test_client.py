"""Scripted sessions through the service print what in-process play prints."""
from __future__ import annotations

import io
import json

import pytest

from planner.game import engine as game, scripted as play
from server.client import Client, RemoteSession, ServiceError
from server.process import free_port


def _discrete(record):
    """What a player sees of a move, and must see the same: who, spin, dot, outcome, draws."""
    return {"turn": record["turn"], "player": record["player"], "character": record["character"],
            "spin": record["spin"], "outcome": record["outcome"], "dot": record["dot"],
            "draws": [(a["effector"], a["colour"], a["result"] == "moved") for a in record["attempts"]],
            "phases": [[c["effector"] for c in ph] for ph in record["phases"]]}


def _untimed(record):
    """A record without its wall-clock timings: everything else must replay."""
    return {k: v for k, v in record.items() if k != "timings_ms"}


def _same(a, b, tol=1e-9, path="record"):
    """Equal structure and strings, numbers equal to `tol`.

    After other collision queries in the same process (tests/test_ik.py run first), a
    distance was seen to differ in its last digit from a fresh worker's: some state in the
    collision stack depends on process history (not yet pinned down). Everything a player
    sees must still be identical.
    """
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), path
        for k in a:
            _same(a[k], b[k], tol, f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, tol, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert abs(a - b) <= tol * max(1.0, abs(a)), (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_remote_session_plays_the_same_game_as_in_process(live):
    outs = {}
    for name, session in (("local", play.LocalSession()), ("remote", RemoteSession(live.url))):
        out, err = io.StringIO(), io.StringIO()
        assert play.run(session, ["talos", "hyq"], 1, {}, 2, True, out=out, err=err) == 0
        outs[name] = [json.loads(line) for line in out.getvalue().splitlines()]
    local, remote = outs["local"], outs["remote"]
    assert len(remote) == len(local) >= 1
    assert [list(r) for r in remote] == [list(r) for r in local]   # same fields, same order
    for r, l in zip(remote, local):
        assert _discrete(r) == _discrete(l)
        # The engine is deterministic across processes: a service worker replays what this
        # process computed, frames included.
        _same(_untimed(r), _untimed(l))
    # the remote records are exactly what the service stored
    session = RemoteSession(live.url)
    session.start(["talos", "hyq"], 2, {})
    _, rec = session.turn()
    client = session.client
    assert {k: v for k, v in rec.items() if k != "motion"} == client.move(session.game_id, 0)
    assert rec["motion"] == client.motion(session.game_id, 0)
    # the text lines agree up to the measured and the validity figures
    lines = {}
    for name, session in (("local", play.LocalSession()), ("remote", RemoteSession(live.url))):
        out = io.StringIO()
        play.run(session, ["talos", "hyq"], 1, {}, 2, False, out=out, err=io.StringIO())
        lines[name] = [line.split("[")[0] for line in out.getvalue().splitlines()[:-1]]
    assert lines["remote"] == lines["local"]


def test_bad_input_comes_back_as_a_game_input_error_naming_the_field(live):
    with pytest.raises(game.GameInputError) as exc:
        RemoteSession(live.url).start(["talos", "robocop"], 0, {})
    assert exc.value.field == "players"
    with pytest.raises(game.GameInputError) as exc:
        RemoteSession(live.url).start(["talos", "hyq"], 0, {"spacing": 99.0})
    assert exc.value.field == "spacing"


def test_a_chosen_move_with_no_solution_comes_back_as_move_infeasible(live):
    session = RemoteSession(live.url, with_motion=False)
    start = session.start(["talos", "hyq"], 0, {})
    with pytest.raises(game.MoveInfeasible) as exc:
        session.turn("left_foot", "red-5")
    assert exc.value.field == "dot" and "reach" in exc.value.reason and exc.value.attempts
    assert session.client.game(session.game_id)["state"] == start
    local = play.LocalSession()
    local.start(["talos", "hyq"], 0, {})
    with pytest.raises(game.MoveInfeasible) as mine:
        local.turn("left_foot", "red-5")
    assert mine.value.message == exc.value.message


def test_an_unreachable_service_is_a_service_error():
    with pytest.raises(ServiceError) as exc:
        Client(f"http://127.0.0.1:{free_port()}", timeout=2).health()
    assert exc.value.error == "unreachable"
    with pytest.raises(game.GameInputError):
        Client("ftp://example")
