"""Issue 12, defect 9: a database that fails answers 503 naming the cause and tells the watchers
the turn failed; `twister serve` refuses a database it cannot use, with a one-line reason."""
from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.process import ROOT, free_port


def _until(ws, kind):
    while True:
        msg = ws.receive()
        if msg.get("text") and json.loads(msg["text"])["type"] == kind:
            return json.loads(msg["text"])


def test_a_locked_database_gives_503_naming_it_and_watchers_get_turn_failed(tmp_path):
    db = tmp_path / "s.sqlite"
    with TestClient(create_app(str(db), turn_workers=1)) as client:
        g = client.post("/api/games", json={"seed": 4}).json()
        with client.websocket_connect(f"/api/games/{g['id']}/stream") as ws:
            _until(ws, "scene")
            other = sqlite3.connect(db, isolation_level=None)
            other.execute("BEGIN IMMEDIATE")   # another writer holds the database
            try:
                r = client.post(f"/api/games/{g['id']}/moves",
                                headers={"Authorization": f"Bearer {g['token']}"})
            finally:
                other.execute("ROLLBACK")
                other.close()
            assert r.status_code == 503, r.text
            body = r.json()
            assert body["error"] == "storage_error" and "locked" in body["message"]
            assert r.headers["retry-after"]
            assert _until(ws, "turn_failed")["error"] == "storage_error"
        assert client.get(f"/api/games/{g['id']}").json()["state"]["turn"] == 0


def _serve(db: str):
    return subprocess.run([sys.executable, "-m", "server.cli", "serve", "--db", db, "--port",
                           str(free_port()), "--workers", "1"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("case", ["empty", "corrupt", "directory", "uncreatable"])
def test_serve_refuses_a_database_it_cannot_use_with_one_line(tmp_path, case):
    path = {"empty": "", "corrupt": str(tmp_path / "c.sqlite"), "directory": str(tmp_path),
            "uncreatable": "/proc/twister/t.sqlite"}[case]
    if case == "corrupt":
        (tmp_path / "c.sqlite").write_bytes(b"SQLite format 3\0" + b"\xff" * 8192)
    try:
        out = _serve(path)
    except subprocess.TimeoutExpired:
        pytest.fail("the server started on a database it cannot use")
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twister serve: "), out.stderr
    assert "Traceback" not in out.stderr
