"""Issue 12, defect 6: a request body is limited before it is read, and a move's token is checked
before its body is parsed (real server; peak RSS read from /proc)."""
from __future__ import annotations

import socket
import threading

import httpx
import pytest

MB = 1 << 20


def _peak_rss(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))


def _rss(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmRSS:"))


def _send_chunked(port: int, path: str, total: int, headers: str = "") -> int:
    """POST `total` bytes as a chunked body (no length up front); the status the server answers."""
    chunk = b"x" * MB
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                  f"{headers}Transfer-Encoding: chunked\r\n\r\n".encode())
        try:
            for _ in range(total // MB):
                s.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
            s.sendall(b"0\r\n\r\n")
        except OSError:   # refused and closed mid-body: what we want
            pass
        return int(s.recv(4096).split(b" ")[1])


@pytest.fixture(scope="module")
def game(live):
    r = httpx.post(f"{live.url}/api/games", json={"seed": 3}, timeout=60)
    assert r.status_code == 201
    return r.json()


def test_a_declared_large_body_gets_413_before_it_is_sent(live):
    with socket.create_connection(("127.0.0.1", live.port), timeout=5) as s:
        s.sendall(b"POST /api/games HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 104857600\r\n\r\n{")
        answer = b""
        while chunk := s.recv(4096):   # no body sent: a server that waits for it times out
            answer += chunk            # the refusal closes the connection
    assert answer.split(b" ")[1] == b"413" and b'"field":"body"' in answer.replace(b" ", b"")


def test_four_concurrent_100_mb_bodies_get_413_and_leave_the_rss_flat(live):
    pid = live.proc.pid
    idle, peak_before = _rss(pid), _peak_rss(pid)
    statuses = []
    threads = [threading.Thread(target=lambda: statuses.append(
        _send_chunked(live.port, "/api/games", 100 * MB))) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert statuses == [413] * 4
    peak = _peak_rss(pid)
    print(f"server RSS peak with 4 concurrent 100 MB bodies: {peak / MB:.0f} MB "
          f"(idle {idle / MB:.0f} MB, peak before {peak_before / MB:.0f} MB)")
    assert peak <= max(peak_before, 1.1 * idle)


def test_a_move_with_a_bad_token_is_refused_before_its_body_is_parsed(live, game):
    url = f"{live.url}/api/games/{game['id']}/moves"
    r = httpx.post(url, content=b"{not json", headers={"Authorization": "Bearer nope"})
    assert r.status_code == 403 and r.json()["field"] == "Authorization"
    r = httpx.post(url, content=b"{not json")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert _send_chunked(live.port, f"/api/games/{game['id']}/moves", 50 * MB,
                         "Authorization: Bearer nope\r\n") == 403
    r = httpx.post(url, content=b"{not json", headers={"Authorization": f"Bearer {game['token']}"})
    assert r.status_code == 422 and r.json()["field"] == "body"
