"""Issue 12, defect 10: HEAD /healthz, security headers, and an Origin check on the requests of
browsers that change games."""
from __future__ import annotations

import pytest


def test_head_healthz_answers_200(client):
    assert client.head("/healthz").status_code == 200


@pytest.mark.parametrize("path", ["/", "/healthz", "/api/games", "/static/game.js",
                                  "/api/games/nope"])
def test_responses_carry_the_security_headers(client, path):
    h = client.get(path).headers
    assert h["x-content-type-options"] == "nosniff"
    csp = h["content-security-policy"]
    assert "frame-ancestors 'none'" in csp and "script-src 'self';" in csp


def test_docs_keep_working_offline_and_cannot_be_framed(client):
    r = client.get("/docs")
    csp = r.headers["content-security-policy"]
    assert r.status_code == 200 and "frame-ancestors 'none'" in csp and "default-src 'self'" in csp
    # Swagger UI's files come from this server, not a CDN
    assert "http" not in r.text.split("<body>")[1].split("SwaggerUIBundle(")[0]
    for asset in ("/static/swagger/swagger-ui-bundle.js", "/static/swagger/swagger-ui.css"):
        assert asset in r.text and client.get(asset).status_code == 200


def test_a_page_elsewhere_cannot_create_or_play_games(client):
    before = len(client.get("/api/games").json()["games"])
    r = client.post("/api/games", json={"seed": 1}, headers={"Origin": "http://evil.example"})
    assert r.status_code == 403 and r.json()["field"] == "Origin"
    assert len(client.get("/api/games").json()["games"]) == before
    r = client.post("/api/games/x/moves", headers={"Origin": "http://evil.example"})
    assert r.status_code == 403 and r.json()["field"] == "Origin"
    # the server's own page (same origin) and scripts (no Origin) may
    assert client.post("/api/games", json={"seed": 1},
                       headers={"Origin": "http://testserver"}).status_code == 201
    assert client.post("/api/games", json={"seed": 1}).status_code == 201
