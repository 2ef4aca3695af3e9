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
