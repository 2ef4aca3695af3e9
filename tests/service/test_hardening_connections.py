"""Issue 12, defect 7: connection caps and idle timeouts (a real `twister serve`; its open sockets
counted with psutil, its memory read from /proc).

The timeouts are given shorter than their defaults so that the tests take seconds."""
from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time

import httpx
import psutil
import pytest

from server.process import LiveServer

MB = 1 << 20


def established(srv) -> int:
    """The server's TCP connections in state ESTABLISHED on its port."""
    return sum(1 for c in psutil.Process(srv.proc.pid).net_connections("tcp")
               if c.status == psutil.CONN_ESTABLISHED and c.laddr and c.laddr.port == srv.port)


def rss(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmRSS:"))


def wait_for(predicate, timeout: float, step: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(step)


def answer(sock: socket.socket, timeout: float = 5.0) -> bytes:
    sock.settimeout(timeout)
    out = b""
    try:
        while chunk := sock.recv(65536):
            out += chunk
    except (TimeoutError, ConnectionResetError):
        pass
    return out


def body_of(raw: bytes) -> dict:
    return json.loads(raw.split(b"\r\n\r\n", 1)[1])


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("conn") / "c.sqlite", workers=1,
                    options=["--header-timeout", "2", "--keep-alive", "1",
                             "--client-connections", "600", "--limit-concurrency", "700",
                             "--ws-send-buffer", "4000000", "--ws-ping", "3"]) as s:
        yield s


def test_300_silent_or_half_sent_connections_are_closed_after_the_header_timeout(srv):
    socks = [socket.create_connection(("127.0.0.1", srv.port)) for _ in range(300)]
    for i, s in enumerate(socks):
        if i % 2:   # half of them start a request and never finish its headers
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ")
    try:
        assert wait_for(lambda: established(srv) >= 300, 5), established(srv)
        held = rss(srv.proc.pid)
        t0 = time.monotonic()
        assert wait_for(lambda: established(srv) == 0, 10), established(srv)
        took = time.monotonic() - t0
        print(f"open sockets 2 s (--header-timeout) after 300 silent connections: "
              f"{established(srv)}, all closed after {took:.1f} s; server RSS with them open "
              f"{held / MB:.0f} MB")
        for s in (socks[0], socks[1]):
            raw = answer(s)
            assert raw.startswith(b"HTTP/1.1 408") and body_of(raw)["field"] == "headers"
    finally:
        for s in socks:
            s.close()
    assert httpx.get(f"{srv.url}/healthz").status_code == 200


def test_a_kept_alive_connection_is_closed_after_the_keep_alive_timeout(srv):
    with socket.create_connection(("127.0.0.1", srv.port)) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        t0 = time.monotonic()
        raw = answer(s, 5)       # the response, then the server closes: recv returns b""
        took = time.monotonic() - t0
        assert raw.startswith(b"HTTP/1.1 200") and body_of(raw)["status"] == "ok"
        assert 0.8 < took < 3, took   # --keep-alive 1


def test_a_slow_request_on_a_kept_alive_connection_times_out_too(srv):
    with socket.create_connection(("127.0.0.1", srv.port)) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        s.settimeout(5)
        head = s.recv(65536)
        while b'"viewers"' not in head:
            head += s.recv(65536)
        assert head.startswith(b"HTTP/1.1 200")
        t0 = time.monotonic()
        try:
            for _ in range(20):  # a header byte every 0.25 s: the keep-alive timer is off
                s.sendall(b"G")
                time.sleep(0.25)
        except OSError:          # answered and closed
            pass
        took = time.monotonic() - t0
        raw = answer(s, 3)
        assert raw.startswith(b"HTTP/1.1 408"), raw[:100]
        assert 1.5 < took < 3.5, took   # --header-timeout 2


def test_one_client_past_its_connection_cap_gets_429_http_and_websocket_alike(tmp_path):
    with LiveServer(tmp_path / "cap.sqlite", workers=1,
                    options=["--client-connections", "5", "--header-timeout", "30"]) as s:
        game = httpx.post(f"{s.url}/api/games", json={"seed": 1}, timeout=60).json()
        held = [ws_connect(s.port, f"/api/games/{game['id']}/stream") for _ in range(3)]
        held += [socket.create_connection(("127.0.0.1", s.port)) for _ in range(2)]
        try:
            assert wait_for(lambda: established(s) == 5, 5)
            with socket.create_connection(("127.0.0.1", s.port)) as extra:
                raw = answer(extra)
            assert raw.startswith(b"HTTP/1.1 429") and b"retry-after: 1" in raw.lower()
            assert body_of(raw)["field"] == "client"
            r = httpx.get(f"{s.url}/healthz")
            assert r.status_code == 429 and r.json()["error"] == "too_many_connections"
        finally:
            for h in held:
                h.close()
        assert wait_for(lambda: httpx.get(f"{s.url}/healthz").status_code == 200, 5)


def test_past_the_concurrency_limit_a_new_connection_gets_503(tmp_path):
    with LiveServer(tmp_path / "lc.sqlite", workers=1,
                    options=["--limit-concurrency", "4", "--header-timeout", "30"]) as s:
        held = [socket.create_connection(("127.0.0.1", s.port)) for _ in range(4)]
        try:
            assert wait_for(lambda: established(s) == 4, 5)
            r = httpx.get(f"{s.url}/healthz")
            assert r.status_code == 503 and r.headers["retry-after"] == "1"
            assert r.json()["error"] == "too_many_connections"
        finally:
            for h in held:
                h.close()
        assert wait_for(lambda: httpx.get(f"{s.url}/healthz").status_code == 200, 5)


# -- WebSockets that do not read ---------------------------------------------------------------
def ws_connect(port: int, path: str, rcvbuf: int | None = None) -> socket.socket:
    """A WebSocket handshake on a raw socket (optionally with a small receive buffer); the
    socket is returned right after the 101, nothing of the stream read."""
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
    head = b""
    s.settimeout(10)
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def ws_send_text(s: socket.socket, text: str) -> None:
    data, mask = text.encode(), os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
    n = len(data)
    head = bytes([0x81, 0x80 | n]) if n < 126 else bytes([0x81, 0xFE]) + struct.pack("!H", n)
    s.sendall(head + mask + masked)


def ws_close_frame(raw: bytes):
    """(code, reason) of the first close frame in a server's byte stream, or None."""
    i = 0
    while i + 2 <= len(raw):
        op, n = raw[i] & 0x0F, raw[i + 1] & 0x7F
        i += 2
        if n == 126:
            n, i = struct.unpack("!H", raw[i:i + 2])[0], i + 2
        elif n == 127:
            n, i = struct.unpack("!Q", raw[i:i + 8])[0], i + 8
        payload, i = raw[i:i + n], i + n
        if op == 0x8:
            return struct.unpack("!H", payload[:2])[0], payload[2:].decode()
    return None


def viewers(srv) -> int:
    return httpx.get(f"{srv.url}/healthz").json()["viewers"]


@pytest.fixture(scope="module")
def played(srv):
    from tests.service.conftest import played_game

    game, frames = played_game(srv.url, seed=2)
    return game


def test_a_watcher_that_stops_reading_is_closed_with_1008_past_the_send_buffer(srv, played):
    s = ws_connect(srv.port, f"/api/games/{played['id']}/stream", rcvbuf=4096)
    try:
        assert wait_for(lambda: viewers(srv) == 1, 10)
        # Each replay queues the move's overlay, frames and the scene's poses for this viewer.
        t0 = time.monotonic()
        sent = 0
        while time.monotonic() - t0 < 15:
            ws_send_text(s, json.dumps({"type": "replay", "turn": 0}))
            sent += 1
            time.sleep(0.055 if sent > 30 else 0.0)   # the burst, then --ws-rate 20
            if sent % 10 == 0 and viewers(srv) == 0:
                break
        assert viewers(srv) == 0, "a watcher that does not read is never dropped"
        raw = answer(s, 1.5)   # it reads now: what was sent, then the close frame
        code, reason = ws_close_frame(raw[raw.index(b"\r\n\r\n") + 4:] if raw.startswith(b"HTTP")
                                      else raw) or (None, None)
        assert code == 1008 and "reading too slowly" in reason, (code, reason, len(raw))
        print(f"slow watcher dropped after {time.monotonic() - t0:.1f} s: {code} {reason!r}")
    finally:
        s.close()
    assert wait_for(lambda: established(srv) == 0, 5)


@pytest.mark.slow
def test_500_websockets_that_never_read_are_dropped_without_growing_memory(srv, played):
    pid = srv.proc.pid
    before = rss(pid)
    socks = []
    try:
        for _ in range(500):   # --client-connections 600 on this server
            socks.append(ws_connect(srv.port, f"/api/games/{played['id']}/stream", rcvbuf=4096))
        assert wait_for(lambda: viewers(srv) == len(socks), 30)
        token = {"Authorization": f"Bearer {played['token']}"}
        peak = rss(pid)
        for _ in range(40):    # a replay to every viewer, again and again
            httpx.post(f"{srv.url}/api/games/{played['id']}/moves/0/replay", headers=token,
                       timeout=30)
            peak = max(peak, rss(pid))
            if viewers(srv) == 0:
                break
            time.sleep(0.3)
        after_replays = rss(pid)
        t0 = time.monotonic()
        # They answer no ping either (--ws-ping 3): gone within 3 + 3 s and the 2 s grace.
        assert wait_for(lambda: established(srv) == 0, 15), established(srv)
        assert viewers(srv) == 0
        print(f"{len(socks)} WebSockets that never read, a replay to each 40 times: server RSS "
              f"{before / MB:.0f} MB before, {after_replays / MB:.0f} MB after, peak "
              f"{peak / MB:.0f} MB; all closed {time.monotonic() - t0:.1f} s after")
        assert peak - before < 200 * MB   # 1.7 GB before: 3.3 MB copied per viewer
    finally:
        for s in socks:
            s.close()
