"""The JSON API: every endpoint, every error, against the real game engine in worker processes."""
from __future__ import annotations

import sqlite3
import tomllib
from pathlib import Path

import numpy as np
import pytest

from planner.characters import CHARACTERS_DIR, load_character
from server.store import decode, encode
from tests.service.helpers import bearer

AUTH = "Authorization"


@pytest.fixture(scope="module")
def game(client):
    r = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 1})
    assert r.status_code == 201, r.text
    return r.json()


def _fresh(client, **body):
    r = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 3, **body})
    assert r.status_code == 201, r.text
    return r.json()


def _error(r, status, field):
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) >= {"error", "field", "message"} and body["message"]
    assert body["field"] == field, body
    return body


# -- reading --------------------------------------------------------------------------------------
def test_healthz_answers_ok(client):
    r = client.get("/healthz")
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_healthz_names_the_database_and_no_broker_by_default(client):
    body = client.get("/healthz").json()
    assert body["database"] == {"kind": "sqlite", "ok": True} and body["broker"] is None


def _metrics(client) -> dict[str, float]:
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    out = {}
    for line in r.text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            out[name] = float(value)
    return out


def test_metrics_count_turns_their_seconds_and_errors_by_kind(client):
    import time

    before = _metrics(client)
    g = _fresh(client)
    assert client.get("/api/games/nosuchgame").status_code == 404
    assert client.post(f"/api/games/{g['id']}/moves", json={"dot": 7}).status_code in (401, 422)
    t0 = time.perf_counter()
    assert client.post(f"/api/games/{g['id']}/moves", headers=bearer(g["token"])).status_code == 200
    wall = time.perf_counter() - t0
    after = _metrics(client)

    def grew(name):
        return after.get(name, 0) - before.get(name, 0)

    assert grew("twister_turns_total") == 1 and grew("twister_turn_seconds_count") == 1
    assert 0 < grew("twister_turn_seconds_sum") <= wall
    assert grew('twister_errors_total{kind="not_found"}') == 1
    assert grew('twister_errors_total{kind="unauthorized"}') + grew(
        'twister_errors_total{kind="invalid"}') == 1
    buckets = sorted((float(k.split('"')[1]), v) for k, v in after.items()
                     if k.startswith("twister_turn_seconds_bucket") and "+Inf" not in k)
    assert [v for _, v in buckets] == sorted(v for _, v in buckets)   # cumulative
    assert after['twister_turn_seconds_bucket{le="+Inf"}'] == after["twister_turns_total"]
    assert after["twister_websocket_clients"] == 0


def test_characters_lists_every_character_file_with_its_effectors(client):
    listed = {c["name"]: c for c in client.get("/api/characters").json()["characters"]}
    files = sorted(Path(CHARACTERS_DIR).glob("*.toml"))
    assert sorted(listed) == sorted(p.stem for p in files)
    for p in files:
        cfg = tomllib.loads(p.read_text())
        assert listed[p.stem]["effectors"] == [e["name"] for e in cfg["effectors"]]


def test_openapi_docs_are_served(client):
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    assert "/api/games/{game_id}/moves" in spec["paths"]
    # the move body documents how a player asks for respins
    respin = spec["components"]["schemas"]["MoveRequest"]["properties"]["respin"]
    assert respin["type"] == "boolean" and respin["default"] is False and "respin" in respin["description"]


def test_created_game_has_id_token_and_the_state_get_returns(client, game):
    assert len(game["token"]) >= 24 and game["id"]
    st = game["state"]
    assert [p["character"] for p in st["players"]] == ["talos", "hyq"]
    assert st["turn"] == 0 and st["status"] == "playing" and "rng" not in st
    got = client.get(f"/api/games/{game['id']}").json()
    assert got["state"] == st and got["computing"] is None
    assert game["token"] not in client.get(f"/api/games/{game['id']}").text
    for p, name in zip(st["players"], ("talos", "hyq")):
        assert len(p["q"]) == load_character(name).model.nq
    listed = client.get("/api/games").json()["games"]
    assert game["id"] in [g["id"] for g in listed]


# -- creating: bad input names the field ----------------------------------------------------------
@pytest.mark.parametrize("body, field", [
    ({"players": ["talos"]}, "players"),
    ({"players": ["talos", "robocop"]}, "players"),
    ({"players": "talos"}, "players"),
    ({"seed": -1}, "seed"),
    ({"seed": "1"}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"colour": "red"}, "colour"),
    ({"spacing": 100.0}, "spacing"),
    ({"spacing": "wide"}, "spacing"),
    ({"lift_spins": 1}, "lift_spins"),
    ({"dot_radius": 0.3}, "dot_radius"),
])
def test_bad_new_game_gets_422_naming_the_field(client, body, field):
    _error(client.post("/api/games", json=body), 422, field)


@pytest.mark.parametrize("content", [b"{not json", b"[1, 2]", b"null3"])
def test_malformed_new_game_body_gets_422(client, content):
    r = client.post("/api/games", content=content, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["field"] in ("body", None)


# -- unknown things ------------------------------------------------------------------------------
@pytest.mark.parametrize("method, path", [
    ("GET", "/api/games/nope"), ("GET", "/api/games/nope/moves"), ("GET", "/api/games/nope/moves/0"),
    ("GET", "/api/games/nope/moves/0/motion"), ("POST", "/api/games/nope/moves"),
    ("POST", "/api/games/nope/moves/0/replay"), ("GET", "/games/nope")])
def test_unknown_game_is_404(client, method, path):
    r = client.request(method, path, headers=bearer("x"))
    assert r.status_code == 404


def test_unknown_move_is_404_naming_turn(client, game):
    _error(client.get(f"/api/games/{game['id']}/moves/999"), 404, "turn")
    _error(client.get(f"/api/games/{game['id']}/moves/999/motion"), 404, "turn")
    assert client.get(f"/api/games/{game['id']}/moves/-1").status_code == 422


# -- moves: auth and input -----------------------------------------------------------------------
def test_move_without_token_is_401_and_with_a_wrong_token_403(client, game):
    url = f"/api/games/{game['id']}/moves"
    _error(client.post(url), 401, AUTH)
    assert client.post(url).headers.get("www-authenticate") == "Bearer"
    _error(client.post(url, headers=bearer("not-the-token")), 403, AUTH)
    other = _fresh(client)
    _error(client.post(url, headers=bearer(other["token"])), 403, AUTH)
    assert client.get(f"/api/games/{game['id']}").json()["state"]["turn"] == 0


@pytest.mark.parametrize("body, status, field", [
    ({"effector": "tail"}, 422, "effector"),
    ({"effector": "left_foot", "dot": "purple-9"}, 422, "dot"),
    ({"dot": "red-2"}, 422, "effector"),
    ({"effector": "left_foot", "dot": 3}, 422, "dot"),
    ({"effector": "left_foot", "action": "jump"}, 422, "action"),
    ({"effector": "left_foot", "action": "lift"}, 422, "action"),
    ({"wings": True}, 422, "wings"),
    ({"turn": 7}, 409, "turn"),
    ({"respin": "yes"}, 422, "respin"),
    ({"effector": "left_foot", "dot": "blue-1", "respin": True}, 422, "respin"),
])
def test_bad_move_gets_an_error_naming_the_field_and_leaves_the_game(client, body, status, field):
    g = _fresh(client)
    r = client.post(f"/api/games/{g['id']}/moves", json=body, headers=bearer(g["token"]))
    _error(r, status, field)
    after = client.get(f"/api/games/{g['id']}").json()["state"]
    assert after == g["state"]
    assert client.get(f"/api/games/{g['id']}/moves").json()["moves"] == []


def test_occupied_dot_is_refused_naming_dot(client):
    g = _fresh(client)
    p0 = g["state"]["players"][0]
    taken = next(d for d in p0["contacts"].values() if d)
    free_effector = next(e for e, d in p0["contacts"].items() if d is None)
    r = client.post(f"/api/games/{g['id']}/moves", json={"effector": free_effector, "dot": taken},
                    headers=bearer(g["token"]))
    _error(r, 422, "dot")


def _stored(client, game_id):
    """The stored game state, the spinner's generator state included."""
    return client.app.state.service.store.get_game(game_id).state


def test_an_impossible_chosen_move_is_422_with_its_reason_and_the_game_unchanged(client):
    g = _fresh(client)
    url = f"/api/games/{g['id']}"
    before = _stored(client, g["id"])
    assert "red-5" not in {d for p in before["players"] for d in p["contacts"].values()}
    # red-5, at the far end of the mat, is free and unblocked but far out of Talos's reach
    r = client.post(f"{url}/moves", json={"effector": "left_foot", "dot": "red-5", "turn": 0},
                    headers=bearer(g["token"]))
    body = _error(r, 422, "dot")
    assert body["error"] == "infeasible" and "red-5" in body["message"] and "reach" in body["reason"]
    assert body["planner_reason"] and body["attempts"][0]["effector"] == "left_foot"
    # nothing stored: state, turn and the spinner's generator are as they were
    assert _stored(client, g["id"]) == before
    assert client.get(url).json()["state"] == g["state"]
    assert client.get(f"{url}/moves").json()["moves"] == []
    assert client.get(url).json()["computing"] is None
    # the player chooses again: a legal move is played at the same turn
    r = client.post(f"{url}/moves", json={"effector": "left_foot", "dot": "blue-1", "turn": 0},
                    headers=bearer(g["token"]))
    assert r.status_code == 200, r.text
    assert r.json()["outcome"] == "moved" and r.json()["dot"] == "blue-1"
    assert r.json()["respun_because"] is None
    assert _stored(client, g["id"])["rng"] == before["rng"]   # a chosen dot uses no spin


def test_an_effector_alone_is_422_unless_respins_are_asked_then_the_record_says_why(client):
    from tests.games import refused_effector_draw

    seed, effector, colour, reason = refused_effector_draw()
    g = _fresh(client, seed=seed)
    url = f"/api/games/{g['id']}"
    before = _stored(client, g["id"])
    r = client.post(f"{url}/moves", json={"effector": effector}, headers=bearer(g["token"]))
    body = _error(r, 422, "effector")
    assert body["error"] == "infeasible" and body["planner_reason"] == reason
    assert body["attempts"][0]["colour"] == colour and colour in body["message"]
    assert _stored(client, g["id"]) == before
    assert client.get(f"{url}/moves").json()["moves"] == []
    r = client.post(f"{url}/moves", json={"effector": effector, "respin": True},
                    headers=bearer(g["token"]))
    assert r.status_code == 200, r.text
    record = r.json()
    assert record["attempts"][0]["colour"] == colour and record["attempts"][0]["result"] == reason
    if record["outcome"] == "fell":
        pytest.skip("no respin of this draw had a solution either")
    assert record["outcome"] == "respun"
    because = record["respun_because"]
    assert (because["effector"], because["colour"], because["planner_reason"]) == (effector, colour, reason)
    assert because["reason"] and because["text"].startswith(f"{effector} {colour}: ")
    assert client.get(f"{url}/moves/0").json()["respun_because"] == because


# -- moves: playing ------------------------------------------------------------------------------
def test_a_move_is_played_recorded_and_its_frames_fetched(client):
    g = _fresh(client)
    url = f"/api/games/{g['id']}"
    r = client.post(f"{url}/moves", headers=bearer(g["token"]))
    assert r.status_code == 200, r.text
    record = r.json()
    assert record["turn"] == 0 and record["player"] == 0 and "motion" not in record
    assert record["outcome"] in ("moved", "respun", "fell")
    assert client.get(f"{url}/moves/0").json() == record
    assert client.get(f"{url}/moves").json()["moves"] == [record]
    motion = client.get(f"{url}/moves/0/motion").json()
    nq = load_character("talos").model.nq
    assert len(motion["q"]) == len(motion["times"])
    assert all(len(q) == nq for q in motion["q"])
    if motion["q"]:
        # evenly spaced frames at (about) the motion's rate
        dt = np.diff(motion["times"])
        assert np.allclose(dt, dt[0]) and abs(dt[0] * motion["rate"] - 1.0) < 0.05
    state = client.get(url).json()["state"]
    assert state["turn"] == 1
    if state["status"] == "playing":
        assert state["to_move"] == 1
        # the mover's configuration is the last frame of its motion
        if motion["q"]:
            assert np.allclose(state["players"][0]["q"], motion["q"][-1], atol=1e-6)
    else:
        assert state["result"]["loser"] == 0


def test_a_finished_game_refuses_moves_with_409(client):
    # no respin, one candidate dot: the first draw a player cannot play ends the game
    g = _fresh(client, max_respins=0, max_candidates=1)
    url = f"/api/games/{g['id']}/moves"
    for _ in range(60):
        r = client.post(url, headers=bearer(g["token"]))
        if r.status_code != 200:
            break
        if client.get(f"/api/games/{g['id']}").json()["state"]["status"] == "finished":
            _error(client.post(url, headers=bearer(g["token"])), 409, "game")
            return
    pytest.fail(f"no game end in 60 turns ({r.status_code} {r.text})")


def test_a_planner_failure_is_an_honest_error_and_the_game_is_unchanged(client, tmp_path):
    g = _fresh(client)
    # corrupt the stored configuration the way a planner bug would meet it: wrong size
    db = client.app.state.service.store.path
    con = sqlite3.connect(db)
    state = decode(con.execute("SELECT state FROM games WHERE id = ?", (g["id"],)).fetchone()[0])
    state["players"][0]["q"] = state["players"][0]["q"][:5]
    con.execute("UPDATE games SET state = ? WHERE id = ?", (encode(state), g["id"]))
    con.commit()
    con.close()
    r = client.post(f"/api/games/{g['id']}/moves", headers=bearer(g["token"]))
    assert 400 <= r.status_code < 500, r.text
    assert r.json()["error"] in ("planner_failed", "invalid")
    after = client.get(f"/api/games/{g['id']}").json()["state"]
    assert after["turn"] == 0 and after["players"][0]["q"] == state["players"][0]["q"]
    assert client.get(f"/api/games/{g['id']}/moves").json()["moves"] == []


def test_dots_say_what_the_player_to_move_may_choose(client, game):
    """GET .../dots: occupied (whose limb), blocked, and per limb why a dot is refused; the
    same verdicts as the planner's own rules (game.occupied_dots, turn.dot_blocked)."""
    from planner.game import engine as engine, turn

    r = client.get(f"/api/games/{game['id']}/dots")
    assert r.status_code == 200
    d = r.json()
    state = client.get(f"/api/games/{game['id']}").json()["state"]
    assert d["turn"] == state["turn"] and d["player"] == state["to_move"]
    occ = engine.occupied_dots(state)
    full = dict(state, rng={})   # the rules need no spinner
    for dot, info in d["dots"].items():
        if dot in occ:
            assert info["occupied"] == {"player": occ[dot][0], "effector": occ[dot][1]}
        else:
            assert info["occupied"] is None
            assert info["blocked"] == turn.dot_blocked(full, state["to_move"], dot)
    me = state["players"][state["to_move"]]
    assert set(d["reach"]) == set(engine.effectors_of(me["character"]))
    for _limb, reasons in d["reach"].items():
        for dot, why in reasons.items():
            if dot in occ or d["dots"][dot]["blocked"]:
                assert why    # the rules refuse it, whatever the reach
    assert any(why is None for reasons in d["reach"].values() for why in reasons.values())
    assert client.get("/api/games/nope!/dots").json()["field"] == "game_id"
    assert client.get("/api/games/nope/dots").status_code == 404


def test_dots_say_which_limbs_may_be_lifted_and_why_not(client):
    """GET .../dots `lifts`: the engine's lift rule told before anything is planned -- null for
    the limbs the spinner may lift (TurnContext.liftable), a reason for the others; a lift
    the endpoint refuses is refused by the game too."""
    from planner.game import turn

    def lifts(g):
        r = client.get(f"/api/games/{g['id']}/dots")
        assert r.status_code == 200, r.text
        return r.json()["lifts"]

    g = _fresh(client, lift_spins=True)
    state = client.get(f"/api/games/{g['id']}").json()["state"]
    liftable = turn.TurnContext.build(dict(state, rng={}), 0).liftable()
    got = lifts(g)
    assert set(got) == {"left_foot", "right_foot", "left_hand", "right_hand"}
    assert {e for e, why in got.items() if why is None} == liftable == {"left_foot", "right_foot"}
    assert got["left_hand"] == got["right_hand"] == "it is not on the mat"
    # a margin deeper than one sole offers: neither foot, with the depth it lacks
    deep = _fresh(client, lift_spins=True, lift_margin=0.07)
    got = lifts(deep)
    for foot in ("left_foot", "right_foot"):
        assert got[foot].startswith("the other limbs cannot hold the body up without it")
        assert "7 cm needed" in got[foot], got[foot]
    r = client.post(f"/api/games/{deep['id']}/moves", json={"effector": "left_foot", "action": "lift"},
                    headers=bearer(deep["token"]))
    assert _error(r, 422, "effector")["error"] == "infeasible"
    # without the lift variant nothing may be lifted, and the schema documents the field
    assert set(lifts(_fresh(client)).values()) == {"lifting is off in this game"}
    schema = client.get("/openapi.json").json()["components"]["schemas"]["DotStatus"]
    assert "lift_margin" in schema["properties"]["lifts"]["description"]


def test_favicon_is_served(client):
    r = client.get("/favicon.ico")
    assert r.status_code == 200 and r.headers["content-type"].startswith("image/svg")


def test_player_tokens_play_their_own_side_only_and_the_game_token_both(client):
    g = client.post("/api/games", json={"seed": 1}).json()
    t0, t1 = g["player_tokens"]
    assert len({g["token"], t0, t1}) == 3
    moves = f"/api/games/{g['id']}/moves"
    # player 1's token cannot play player 0's turn: refused before anything is computed
    r = client.post(moves, headers={"Authorization": f"Bearer {t1}"})
    assert r.status_code == 403 and r.json()["field"] == "Authorization" and "player 1" in r.json()["message"]
    assert client.get(f"/api/games/{g['id']}").json()["state"]["turn"] == 0
    # a forged player token is no token of this game
    r = client.post(moves, headers={"Authorization": f"Bearer p0.{t0[3:][::-1]}"})
    assert r.status_code == 403
    # another game's player token does not play this one
    other = client.post("/api/games", json={"seed": 2}).json()
    other_token = other["player_tokens"][0]
    assert client.post(moves, headers={"Authorization": f"Bearer {other_token}"}).status_code == 403
    assert client.post(moves, headers={"Authorization": f"Bearer {t0}"}).status_code == 200
    assert client.post(moves, headers={"Authorization": f"Bearer {t0}"}).status_code == 403
    # the game's token still plays either side (player 1 now)
    st = client.get(f"/api/games/{g['id']}").json()["state"]
    if st["status"] == "playing":
        assert client.post(moves, headers={"Authorization": f"Bearer {g['token']}"}).status_code == 200


def test_a_move_request_names_its_style_and_the_record_keeps_it(client):
    g = client.post("/api/games", json={"seed": 1}).json()
    auth = {"Authorization": f"Bearer {g['token']}"}
    r = client.post(f"/api/games/{g['id']}/moves", json={"style": "moonwalk"}, headers=auth)
    assert r.status_code == 422 and r.json()["field"] == "style"
    r = client.post(f"/api/games/{g['id']}/moves", json={"style": "tired"}, headers=auth)
    assert r.status_code == 200 and r.json()["style"] == "tired"
    assert client.get(f"/api/games/{g['id']}/moves/0").json()["style"] == "tired"
