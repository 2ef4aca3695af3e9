"""Per-player tokens: each plays only its own side; the game's token plays both.

A player's token is an HMAC of the player index keyed by the hash of the game's token, which
only the database holds: the server recomputes it to check one, so nothing new is stored, and
nobody without the game's token or the database can make one.
"""

from __future__ import annotations

import base64
import hashlib
import hmac


def player_token(token_hash: str, index: int) -> str:
    digest = hmac.new(token_hash.encode(), f"twister-player:{index}".encode(), hashlib.sha256).digest()
    return "p" + str(index) + "." + base64.urlsafe_b64encode(digest[:24]).decode()


def side_of(token: str, token_hash: str) -> int | None:
    """0 or 1 when `token` is that player's token of the game, else None."""
    for i in (0, 1):
        if hmac.compare_digest(token, player_token(token_hash, i)):
            return i
    return None
