from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.app import create_app


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """A whole service (worker processes included) on a fresh SQLite file, per test module."""
    db = tmp_path_factory.mktemp("db") / "twister.sqlite"
    with TestClient(create_app(str(db), turn_workers=2)) as c:
        yield c


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A real `twister serve` process (uvicorn, its own process group) per test module."""
    from server.process import LiveServer

    with LiveServer(tmp_path_factory.mktemp("live") / "twister.sqlite") as srv:
        yield srv


def played_game(base_url: str, seed: int = 1) -> tuple[dict, int]:
    """A new game whose first move has frames: (game, number of frames of move 0)."""
    import httpx

    for s in range(seed, seed + 10):
        g = httpx.post(f"{base_url}/api/games", json={"seed": s}, timeout=60).json()
        r = httpx.post(f"{base_url}/api/games/{g['id']}/moves", timeout=120,
                       headers={"Authorization": f"Bearer {g['token']}"})
        assert r.status_code == 200, r.text
        frames = len(httpx.get(f"{base_url}/api/games/{g['id']}/moves/0/motion").json()["q"])
        if frames:
            return g, frames
    raise AssertionError("no first move with frames in 10 seeds")
