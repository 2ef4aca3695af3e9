"""planner.game.records: the move records of seeded games are exactly what the TypedDicts
say (every declared key present unless marked optional, no key undeclared, each value of
its declared kind), walked by hand with typing's own introspection (not by pydantic, which
the service uses to serve them), and /docs shows them as the moves' response models."""
from __future__ import annotations

import types
import typing
from typing import NotRequired

import pytest
from typing_extensions import get_type_hints, is_typeddict

from planner.game import engine as game, records, turn
from tests.games import seeded_records


def conforms(value, tp, where: str = "record") -> list[str]:
    """Why `value` is not of type `tp` (TypedDicts, lists, unions, Literals, scalars)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is NotRequired:
        return conforms(value, args[0], where)
    if is_typeddict(tp):
        if not isinstance(value, dict):
            return [f"{where}: {type(value).__name__}, not a {tp.__name__}"]
        hints = get_type_hints(tp, include_extras=True)
        problems = [f"{where}.{k}: not declared in {tp.__name__}" for k in value if k not in hints]
        problems += [f"{where}.{k}: missing" for k in tp.__required_keys__ if k not in value]
        for k, v in value.items():
            if k in hints:
                problems += conforms(v, hints[k], f"{where}.{k}")
        return problems
    if origin in (typing.Union, types.UnionType):
        tries = [conforms(value, a, where) for a in args]
        return [] if any(not t for t in tries) else min(tries, key=len)
    if origin is typing.Literal:
        return [] if value in args else [f"{where}: {value!r} not one of {args}"]
    if origin is list:
        if not isinstance(value, list):
            return [f"{where}: {type(value).__name__}, not a list"]
        return [p for i, v in enumerate(value) for p in conforms(v, args[0], f"{where}[{i}]")]
    if tp is type(None):
        return [] if value is None else [f"{where}: {value!r} is not null"]
    if tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return [] if ok else [f"{where}: {value!r} is not a number"]
    if tp in (int, str, bool):
        ok = isinstance(value, tp) and (tp is bool or not isinstance(value, bool))
        return [] if ok else [f"{where}: {value!r} is not {tp.__name__}"]
    raise AssertionError(f"{where}: conforms() does not know {tp!r}")


def test_conforms_finds_what_is_wrong():
    ok = {"dot": "red-1", "result": None}
    assert conforms(ok, records.Candidate) == []
    assert conforms({"dot": "red-1"}, records.Candidate) == ["record.result: missing"]
    assert conforms({**ok, "extra": 1}, records.Candidate) == ["record.extra: not declared in Candidate"]
    assert conforms({"dot": 3, "result": None}, records.Candidate) == ["record.dot: 3 is not str"]
    spin = {"effector": "left_foot", "colour": None, "action": "hop", "explicit": False}
    assert conforms(spin, records.Spin) == ["record.action: 'hop' not one of ('place', 'lift')"]


@pytest.mark.parametrize("players", [("talos", "hyq"), ("anymal", "hyq")])
def test_the_records_of_seeded_games_are_what_records_declares(players):
    recs = seeded_records(players, 1, 8)
    assert {r["outcome"] for r in recs} & {"moved", "respun"}
    for r in recs:
        assert conforms(r, records.MoveRecord, f"turn {r['turn']}") == []
        assert conforms(game.move_record_summary(r), records.MoveSummary) == []


def test_a_fallen_turn_and_a_lift_draw_are_what_records_declares(monkeypatch):
    st = game.new_game(("talos", "hyq"), 3, {"lift_spins": True, "lift_probability": 0.5,
                                             "max_respins": 20})

    def refuse(ctx, spin, dot=None, retries=True):
        return turn.AttemptResult(False, "refused by the test", [])

    monkeypatch.setattr(turn, "attempt", refuse)
    _, rec = game.play_turn(st)
    assert rec["outcome"] == "fell" and any(a["action"] == "lift" for a in rec["attempts"])
    assert conforms(rec, records.MoveRecord) == []
    played = list(seeded_records(("talos", "hyq"), 1, 8)[0])
    assert list(rec) == played


def test_docs_show_what_a_move_returns():
    from fastapi.testclient import TestClient

    from server.app import create_app

    schema = TestClient(create_app(":memory:")).get("/openapi.json").json()
    comps = schema["components"]["schemas"]
    assert {"MoveSummary", "MotionRecord", "Validation", "Attempt"} <= set(comps)
    ok = schema["paths"]["/api/games/{game_id}/moves"]["post"]["responses"]["200"]
    assert ok["content"]["application/json"]["schema"]["$ref"].endswith("/MoveSummary")
    motion = schema["paths"]["/api/games/{game_id}/moves/{turn}/motion"]["get"]["responses"]["200"]
    assert motion["content"]["application/json"]["schema"]["$ref"].endswith("/MotionRecord")
    assert set(comps["Validation"]["properties"]) >= {"frames_valid", "min_distance_other"}


def test_records_keep_the_declared_order():
    """The service's replies are serialised in the order records declares: the engine writes
    its records in that order, played or fallen, so a reply reads as the record does."""
    order = [k for k in records.MoveRecord.__annotations__ if k != "motion"]
    order.insert(order.index("com_curve") + 1, "motion")
    for r in seeded_records(("talos", "hyq"), 1, 8):
        assert list(r) == order, r["turn"]
    assert list(records.MoveSummary.__annotations__) == [k for k in order if k != "motion"]
