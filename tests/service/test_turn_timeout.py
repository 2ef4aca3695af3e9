"""A turn that overruns the service's time budget gets a 504 and leaves the game as it was."""
from __future__ import annotations

from fastapi.testclient import TestClient

from server.app import create_app


def test_an_overrunning_turn_answers_504_and_frees_the_game(tmp_path):
    with TestClient(create_app(str(tmp_path / "t.sqlite"), turn_workers=1,
                               turn_timeout=0.05)) as client:
        game = client.post("/api/games", json={"players": ["talos", "hyq"], "seed": 4}).json()
        auth = {"Authorization": f"Bearer {game['token']}"}
        r = client.post(f"/api/games/{game['id']}/moves", headers=auth)
        assert r.status_code == 504
        assert r.json()["error"] == "turn_timeout"
        after = client.get(f"/api/games/{game['id']}").json()
        assert after["state"]["turn"] == 0
        assert not after["computing"]
        assert client.get(f"/api/games/{game['id']}/moves").json()["moves"] == []
