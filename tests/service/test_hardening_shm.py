"""Issue 12, defect 10 (rest): the database's side files going bad under a running server (its
WAL-index `-shm` truncated and made unwritable, as a full disk or another program would) must
not kill it with SIGBUS and no log line: requests keep getting answers (a 503 naming the
database at worst) and the server keeps running."""
from __future__ import annotations

import os
from pathlib import Path

import httpx

from server.process import LiveServer


def test_a_truncated_unwritable_shm_file_does_not_kill_the_server(tmp_path):
    db = tmp_path / "b.sqlite"
    with LiveServer(db, workers=1) as srv:
        g = httpx.post(f"{srv.url}/api/games", json={"seed": 1}, timeout=60)
        assert g.status_code == 201
        for side in (Path(f"{db}-shm"), Path(f"{db}-wal")):
            if side.exists():
                os.truncate(side, 0)
                side.chmod(0)
        statuses = []
        for seed in range(2, 6):
            try:
                r = httpx.post(f"{srv.url}/api/games", json={"seed": seed}, timeout=60)
                statuses.append(r.status_code)
                assert r.status_code in (201, 503), r.text
                if r.status_code == 503:
                    assert r.json()["error"] == "storage_error"
            except httpx.TransportError as exc:
                statuses.append(type(exc).__name__)
            assert httpx.get(f"{srv.url}/api/games/{g.json()['id']}", timeout=10).status_code \
                in (200, 503)
        assert srv.proc.poll() is None, f"server died ({srv.proc.returncode}): {statuses}"
        assert all(s in (201, 503) for s in statuses), statuses
