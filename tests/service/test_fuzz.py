"""schemathesis over the OpenAPI spec: no input gets a 5xx.

The default run is short (a few dozen examples per operation); `pytest -m slow` runs a longer
one. Each generated case is sent twice: as generated, and aimed at a real game with its real
token, so that the move endpoints see their bodies validated for real, not only refused by
the 404/401 in front of them.
"""
from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from server.process import LiveServer


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("db") / "fuzz.sqlite") as srv:
        r = httpx.post(f"{srv.url}/api/games", json={"seed": 4}, timeout=120)
        assert r.status_code == 201
        srv.game = r.json()
        yield srv


def _operations(live):
    schema = schemathesis.openapi.from_url(f"{live.url}/openapi.json")
    ops = [r.ok() for r in schema.get_all_operations()]
    assert len(ops) >= 9
    return ops


def _fuzz(live, examples: int, derandomize: bool):
    for op in _operations(live):
        @given(case=op.as_strategy())
        @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck),
                  derandomize=derandomize, database=None)
        def run(case):
            _check(case, live)
            _check(_aimed(case, live), live)

        run()


def _check(case, live):
    r = case.call(base_url=live.url, timeout=120)
    assert r.status_code < 500, f"{case.method} {case.formatted_path} -> {r.status_code}: {r.text[:500]}"
    if r.status_code >= 400 and case.formatted_path.startswith("/api/"):
        body = r.json()   # every API error is JSON and says what is wrong
        assert body.get("message"), body


def _aimed(case, live):
    if "game_id" in (case.path_parameters or {}):
        case.path_parameters["game_id"] = live.game["id"]
        case.headers = dict(case.headers or {}, Authorization=f"Bearer {live.game['token']}")
    return case


def test_no_input_gets_a_server_error(live):
    _fuzz(live, examples=12, derandomize=True)


@pytest.mark.slow
def test_no_input_gets_a_server_error_long(live):
    _fuzz(live, examples=150, derandomize=False)
