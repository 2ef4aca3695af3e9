"""What every HTTP request goes through before a route sees it (an ASGI middleware).

1. A body declared larger than the limit gets 413 before a byte of it is read.
2. A state-changing request (POST, PUT, PATCH, DELETE) that a browser sends from another site --
   its Origin is not this server's Host -- gets 403 naming Origin: a web page elsewhere cannot
   create games or play them. Clients that send no Origin (scripts, curl) are not concerned.
3. A request that plays a game (POST .../moves, POST .../moves/N/replay) has its token
   checked before its body is read: 404 unknown game, 401 no token, 403 wrong token.
4. The body is read up to the limit (a chunked body without a length too): past it, 413.
Refusals close the connection, so the unread rest of a body is never read.
"""

from __future__ import annotations

import json
import re

from server.metrics import METRICS

PLAYS = re.compile(r"^/api/games/([A-Za-z0-9_-]{1,64})/moves(?:/[0-9]{1,7}/replay)?$")


class Guard:
    def __init__(self, app, max_body: int, authorize):
        """`await authorize(game_id, authorization_header)` raises the route's error or returns."""
        self.app, self.max_body, self.authorize = app, max_body, authorize

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = _header(scope, b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_body):
            return await self._too_large(send)
        refusal = _check_origin(scope) or await self._check_token(scope)
        if refusal is not None:
            return await _json(send, *refusal)
        body, ok = await _read_body(receive, self.max_body)
        if not ok:
            return await self._too_large(send)
        await self.app(scope, _replay(body, receive), send)

    async def _check_token(self, scope):
        match = PLAYS.match(scope["path"]) if scope["method"] == "POST" else None
        if match is None:
            return None
        try:
            await self.authorize(match.group(1), _header(scope, b"authorization"))
        except Exception as exc:  # the route's ApiError, or anything with its attributes
            if not hasattr(exc, "status"):
                raise
            return exc.status, exc.error, exc.message, exc.field, exc.headers
        return None

    async def _too_large(self, send):
        await _json(
            send,
            413,
            "too_large",
            f"the request body is larger than {self.max_body} bytes (twister serve --max-body)",
            "body",
        )


def _check_origin(scope):
    if scope["method"] not in ("POST", "PUT", "PATCH", "DELETE"):
        return None
    origin = _header(scope, b"origin")
    if origin is None:
        return None
    host = _header(scope, b"host") or ""
    if origin.lower() in (f"http://{host}".lower(), f"https://{host}".lower()):
        return None
    return (
        403,
        "forbidden_origin",
        f"requests from the page at {origin!r} may not change games on this server",
        "Origin",
        None,
    )


def _header(scope, name: bytes) -> str | None:
    for key, value in scope["headers"]:
        if key == name:
            return value.decode("latin-1").strip()
    return None


async def _read_body(receive, limit: int) -> tuple[bytes, bool]:
    chunks, size = [], 0
    while True:
        msg = await receive()
        if msg["type"] != "http.request":
            return b"", True  # the client went away; the app sees an empty body, then that
        chunk = msg.get("body", b"")
        size += len(chunk)
        if size > limit:
            return b"", False
        chunks.append(chunk)
        if not msg.get("more_body", False):
            return b"".join(chunks), True


def _replay(body: bytes, receive):
    given = False

    async def replayed():
        nonlocal given
        if not given:
            given = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replayed


async def _json(send, status, error, message, field=None, headers=None):
    METRICS.error(error)
    payload = json.dumps({"error": error, "field": field, "message": message}).encode()
    head = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(payload)).encode()),
        (b"connection", b"close"),
    ]
    head += [(k.lower().encode(), str(v).encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": head})
    await send({"type": "http.response.body", "body": payload})
