"""Connection limits below the ASGI application: uvicorn's HTTP and WebSocket protocols, extended.

uvicorn (h11) closes a keep-alive connection idle past --keep-alive, but it has no timeout for a
request whose headers never complete, no cap on connections and no way for the application to
drop a WebSocket whose peer stopped reading (a close frame sent through ASGI waits for the peer
to drain what is already buffered). So, per connection:

- at accept, a connection past --limit-concurrency (all clients) gets 503, past
  --client-connections (the same client address, HTTP and WebSocket alike) 429, both JSON with
  `Retry-After`, and is closed;
- a request whose headers are not complete --header-timeout seconds after its connection opened
  (or after its first byte, on a kept-alive connection) gets 408 JSON and is closed: 300 silent
  or half-sent connections hold nothing past it;
- a WebSocket's scope carries `twister.drop(code, reason)`: it writes the close frame past the
  buffered output and aborts the connection DROP_GRACE seconds later unless the peer answers,
  which server/stream.py calls for a viewer whose pending output passes --ws-send-buffer; a
  WebSocket that does not answer uvicorn's keepalive ping (20 s, 20 s) is aborted the same way,
  where uvicorn would wait forever for it to read. A WebSocket's kernel send buffer is fixed
  (WS_SNDBUF) instead of growing to megabytes, and a message larger than FRAGMENT (the scene's
  meshes: 3 MB) is sent in fragments, each once the previous has drained: uvicorn would copy all
  of it into the transport's buffer at once, 3 MB held per viewer that does not read.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections import defaultdict

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.protocols.utils import ClientDisconnected
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol
from websockets.exceptions import InvalidState

from server.limits import Limits

DROP_GRACE = 2.0  # seconds a dropped WebSocket has to read its close frame
WS_SNDBUF = 64 * 1024  # kernel send buffer of a WebSocket (bytes; Linux doubles it)
FRAGMENT = 64 * 1024  # a larger WebSocket message is sent as fragments of this size


class Registry:
    """The open connections (their transports) by client address."""

    def __init__(self):
        self.by_client: dict[str, set] = defaultdict(set)

    def _live(self, transports: set) -> set:
        dead = {t for t in transports if t.is_closing()}
        transports -= dead
        return transports

    def total(self) -> int:
        return sum(len(self._live(ts)) for ts in self.by_client.values())

    def count(self, client: str) -> int:
        return len(self._live(self.by_client[client]))

    def add(self, client: str, transport) -> None:
        self.by_client[client].add(transport)

    def remove(self, client: str, transport) -> None:
        ts = self.by_client.get(client)
        if ts is not None:
            ts.discard(transport)
            if not ts:
                del self.by_client[client]


def _refuse(
    transport,
    status: int,
    phrase: str,
    error: str,
    message: str,
    field: str | None,
    retry_after: int | None = None,
) -> None:
    body = json.dumps({"error": error, "field": field, "message": message}).encode()
    head = [
        f"HTTP/1.1 {status} {phrase}",
        "content-type: application/json",
        f"content-length: {len(body)}",
        "connection: close",
    ]
    if retry_after is not None:
        head.append(f"retry-after: {retry_after}")
    transport.write(("\r\n".join(head) + "\r\n\r\n").encode() + body)
    transport.close()


def protocols(limits):
    """uvicorn's (http, ws) protocol classes holding to `limits` (server/limits.Limits)."""
    registry = Registry()
    ws = type("WS", (_LimitedWS,), {"registry": registry})
    http = type("HTTP", (_LimitedHTTP,), {"limits": limits, "registry": registry})
    return http, ws, registry


class _LimitedHTTP(H11Protocol):
    """uvicorn's HTTP protocol holding to `limits`; protocols() makes one per server."""

    limits: Limits
    registry: Registry

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._client_key = self.client[0] if self.client else "?"
        self._header_timer: asyncio.TimerHandle | None = None
        if self.registry.total() >= self.limits.limit_concurrency:
            self.logger.warning(
                "refused a connection: %d open (--limit-concurrency)", self.limits.limit_concurrency
            )
            return _refuse(
                transport,
                503,
                "Service Unavailable",
                "too_many_connections",
                f"the server has {self.limits.limit_concurrency} connections open "
                "(twister serve --limit-concurrency); retry later",
                None,
                1,
            )
        if self.registry.count(self._client_key) >= self.limits.client_connections:
            return _refuse(
                transport,
                429,
                "Too Many Requests",
                "too_many_connections",
                f"this client has {self.limits.client_connections} connections open "
                "(twister serve --client-connections); close some and retry",
                "client",
                1,
            )
        self.registry.add(self._client_key, transport)
        self._arm()

    def connection_lost(self, exc) -> None:
        self._disarm()
        self.registry.remove(self._client_key, self.transport)
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.transport.is_closing() or self.transport.get_protocol() is not self:
            self._disarm()  # closed, or upgraded to a WebSocket
        elif self.conn.their_state is h11.IDLE:
            self._arm()  # a request started but its headers are not all here
        else:
            self._disarm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        # Idle again: --keep-alive governs until the next request's first byte.
        self._disarm()

    def handle_websocket_upgrade(self, event) -> None:
        self._disarm()
        self.registry.remove(self._client_key, self.transport)
        super().handle_websocket_upgrade(event)
        protocol = self.transport.get_protocol()
        if isinstance(protocol, _LimitedWS):
            protocol._client_key = self._client_key
            self.registry.add(self._client_key, self.transport)

    def _arm(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self.limits.header_timeout, self._late)

    def _disarm(self) -> None:
        if getattr(self, "_header_timer", None) is not None:
            self._header_timer.cancel()  # type: ignore[union-attr]  # the getattr above checked it
            self._header_timer = None

    def _late(self) -> None:
        self._header_timer = None
        if self.transport.is_closing() or self.conn.their_state is not h11.IDLE:
            return
        if self.transport.get_protocol() is not self:
            return
        _refuse(
            self.transport,
            408,
            "Request Timeout",
            "request_timeout",
            f"the request's headers did not arrive within {self.limits.header_timeout:g} s "
            "(twister serve --header-timeout)",
            "headers",
        )


class _LimitedWS(WebSocketsSansIOProtocol):
    """uvicorn's WebSocket protocol: counted per client, large messages fragmented, and a
    drop that does not wait for a peer that does not read; protocols() makes one per server."""

    registry: Registry
    _client_key: str | None = None

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        sock = transport.get_extra_info("socket")
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, WS_SNDBUF)
            except OSError:
                pass

    async def send(self, message) -> None:
        if message["type"] != "websocket.send":
            return await super().send(message)
        if not hasattr(self, "_send_lock"):
            self._send_lock = asyncio.Lock()
        async with self._send_lock:  # a fragmented message is never interleaved
            data = message.get("bytes")
            binary = data is not None
            if not binary:
                data = (message.get("text") or "").encode()
            if len(data) <= FRAGMENT:
                return await super().send(message)
            await self._fragments(memoryview(data), binary)

    async def _fragments(self, data: memoryview, binary: bool) -> None:
        for start in range(0, len(data), FRAGMENT):
            await self.writable.wait()
            if self.disconnected:
                raise ClientDisconnected()
            if self.close_sent:
                raise RuntimeError("the WebSocket is closing")
            piece, fin = data[start : start + FRAGMENT], start + FRAGMENT >= len(data)
            try:
                if start == 0:
                    (self.conn.send_binary if binary else self.conn.send_text)(piece, fin=fin)
                else:
                    self.conn.send_continuation(piece, fin=fin)
            except InvalidState:
                raise ClientDisconnected() from None
            self.transport.write(b"".join(self.conn.data_to_send()))

    def connection_lost(self, exc) -> None:
        if self._client_key is not None:
            self.registry.remove(self._client_key, self.transport)
        super().connection_lost(exc)

    def handle_connect(self, event) -> None:
        super().handle_connect(event)
        scope = getattr(self, "scope", None)
        if scope is not None:
            scope["extensions"]["twister.drop"] = self.drop

    def keepalive_timeout(self) -> None:
        # uvicorn closes, which waits for a peer that does not read to drain: abort after
        # the grace instead.
        super().keepalive_timeout()
        self.loop.call_later(DROP_GRACE, self.transport.abort)

    def drop(self, code: int, reason: str) -> None:
        """Close now, whatever the peer has left unread: the close frame goes after the
        buffered output, and the connection is aborted DROP_GRACE s later."""
        if self.transport.is_closing() or self.close_sent:
            return
        self.queue.put_nowait({"type": "websocket.disconnect", "code": code, "reason": reason})
        try:
            self.conn.send_close(code, reason)
            self.transport.write(b"".join(self.conn.data_to_send()))
        except Exception:  # the protocol state refuses: abort without the frame
            pass
        self.close_sent = True
        self.writable.set()  # a send waiting for the peer to drain: it fails now
        if self.close_timer is not None:
            self.close_timer.cancel()
        self.close_timer = self.loop.call_later(DROP_GRACE, self.transport.abort)
