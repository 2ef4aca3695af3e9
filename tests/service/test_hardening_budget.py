"""Issue 12, defect 3: a new game's options are held to the server's per-turn CPU budget; past
it, 422 naming the option. A move at the largest allowed options stays cheap."""
from __future__ import annotations

import time

import psutil
import pytest


@pytest.mark.parametrize("options, field", [
    ({"motion_rate": 500, "speed": 0.1}, "motion_rate"),
    ({"motion_rate": 100, "speed": 0.5}, "speed"),
    ({"speed": 0.1}, "speed"),
    ({"max_candidates": 24}, "max_candidates"),
    ({"max_respins": 20, "max_candidates": 4}, "max_candidates"),
])
def test_options_past_the_cpu_budget_get_422_naming_the_option(client, options, field):
    r = client.post("/api/games", json={"seed": 1, **options})
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and "twister serve" in r.json()["message"]


def test_a_move_at_the_largest_allowed_options_stays_within_budget(client):
    r = client.post("/api/games", json={"seed": 4, "motion_rate": 100, "speed": 1.0,
                                        "max_candidates": 6, "max_respins": 10})
    assert r.status_code == 201, r.text
    g = r.json()
    # the processes that may compute the move (not the one that computes watched games' next
    # spins ahead, which may still be starting up beside it)
    ahead = set(client.app.state.service.workers.prefetch.pids())
    workers = [p for p in psutil.Process().children() if p.pid not in ahead]
    cpu0 = sum(sum(p.cpu_times()[:2]) for p in workers)
    t0 = time.perf_counter()
    r = client.post(f"/api/games/{g['id']}/moves", headers={"Authorization": f"Bearer {g['token']}"})
    assert r.status_code == 200, r.text
    cpu = sum(sum(p.cpu_times()[:2]) for p in workers) - cpu0
    print(f"move at the largest allowed options: {cpu:.2f} s CPU, "
          f"{time.perf_counter() - t0:.2f} s wall")
    # 4.0-4.3 CPU-s measured alone before the motion was retimed around its joint jolts
    # (planner/wholebody/retiming.py: an LP and the resampled frames' collision queries), 4.6-5.5 after
    assert cpu < 6.0
