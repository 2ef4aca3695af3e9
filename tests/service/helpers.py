"""Helpers shared by the service tests: the bearer header, the decoded Meshcat wire, the
stored game state the store tests write."""
from __future__ import annotations

import math

import numpy as np
import umsgpack

from server import meshcat_wire as wire


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def decoded(blob: bytes) -> list[dict]:
    """The Meshcat commands of one bundle of the wire."""
    return [umsgpack.unpackb(m) for m in wire.unbundle(blob)]


def matrices(blob: bytes) -> dict:
    """{path: 4x4 placement} of the set_transform commands of one bundle."""
    return {d["path"]: np.array(d["matrix"]).reshape(4, 4).T
            for d in decoded(blob) if d["type"] == "set_transform"}


def store_state(turn: int = 0, status: str = "playing") -> dict:
    """A game state whose floats only round-trip if the store keeps them bit for bit."""
    return {"version": 1, "turn": turn, "status": status, "to_move": turn % 2,
            "players": [{"character": "talos", "q": [0.1 * k + 1e-17 for k in range(39)]},
                        {"character": "hyq", "q": [math.pi / (k + 1) for k in range(19)]}]}
