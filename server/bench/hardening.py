"""Bench section `hardening` (issue 12): real `twister serve` processes attacked from outside.

- `hardening.body_rss`: server RSS peak with 4 concurrent 100 MB chunked bodies, over idle
  (target 1.1; each gets 413 before it is parsed);
- `hardening.silent_sockets`: the server's ESTABLISHED sockets --header-timeout + 2 s after 300
  silent or half-sent connections (target 0, at 60 s);
- `hardening.healthz.p99`: GET /healthz latency while one watcher sends 10,000 replay messages
  as fast as it can (target 50 ms);
- `hardening.turn.p95`: default games' turns (at least TURNS, seeds 41, 42, ...) next to two
  games at the largest options the default budgets allow (motion_rate 100, speed 1,
  max_candidates 6, max_respins 10) playing without pause, over the same turns alone (same seed:
  the same moves, records compared), alone and crowded interleaved game by game (target 1.5);
- `hardening.worker_freed`: seconds from a turn's 504 (--turn-timeout) to its worker process
  gone (target 1 s);
- `hardening.orphans`: worker processes alive 5 s after SIGKILL of the server alone (target 0);
- `hardening.idle_games_rss`: RSS of a server of its own (embedded SQLite in a temp dir) after
  GAMES games created through the API and each game's stream opened once, read until its scene
  arrived (some 3 MB) and closed (two clients at once), then 5 s idle, over the same server
  fresh (started, idle, its workers' imports done: RSS steady for 1 s) (target 1.2): the server
  process alone, and (`with_workers`) with its worker processes' RSS summed, since the views are
  built in a worker (their first view loads the planner: `after_one_game_*`).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import statistics
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import psutil
from websockets.sync.client import connect

from planner.bench import figure
from server.limits import Limits
from server.process import LiveServer

MB = 1 << 20
HEAVY = {"motion_rate": 100, "speed": 1.0, "max_candidates": 6, "max_respins": 10}
TURNS = 24  # default-game turns on each side of hardening.turn.p95
GAMES = 200  # games watched once in hardening.idle_games_rss


def run():
    with tempfile.TemporaryDirectory(prefix="twister-bench-") as tmp:
        with LiveServer(Path(tmp) / "i.sqlite", workers=2) as srv:
            yield from _idle_games_rss(srv)
        with LiveServer(Path(tmp) / "h.sqlite", workers=2, options=["--client-connections", "400"]) as srv:
            yield from _body_rss(srv)
            yield from _silent_sockets(srv)
            yield from _replay_flood(srv)
            yield from _turn_ratio(srv)
        with LiveServer(Path(tmp) / "t.sqlite", workers=1, options=["--turn-timeout", "0.5"]) as srv:
            yield from _worker_freed(srv)
        srv = LiveServer(Path(tmp) / "o.sqlite", workers=2).start()
        try:
            yield from _orphans(srv)
        finally:
            srv.stop()


def _status(pid: int, key: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key + ":"))


def _rss(srv) -> tuple[int, int, int]:
    """(server RSS, summed RSS of its child processes: the turn and view workers and
    multiprocessing's resource tracker, how many children), bytes."""

    server = psutil.Process(srv.proc.pid)
    workers = 0
    n = 0
    for p in server.children(recursive=True):
        try:
            workers += p.memory_info().rss
            n += 1
        except psutil.NoSuchProcess:
            pass
    return server.memory_info().rss, workers, n


def _watch_once(ws_url: str) -> int:
    """Open a game's stream, read until its scene has arrived, close: bytes received."""

    got = 0
    with connect(ws_url, max_size=None, open_timeout=60) as ws:
        while True:
            msg = ws.recv(timeout=120)
            got += len(msg)
            if isinstance(msg, str) and json.loads(msg).get("type") == "scene":
                return got


def _settle(srv, seconds: float) -> None:
    deadline = time.perf_counter() + 30
    while (
        httpx.get(f"{srv.url}/healthz", timeout=30).json().get("viewers", 0)
        and time.perf_counter() < deadline
    ):
        time.sleep(0.1)
    time.sleep(seconds)


def _idle_games_rss(srv, games: int = GAMES, clients: int = 2):
    """200 games watched once take some 50 s here (2 cores): 0.07 s to create one, 0.18 s to
    build and send its scene, two clients at once. The server cannot be asked to collect
    garbage (no endpoint does): the figure is what it holds after 5 s idle."""

    ws = srv.url.replace("http", "ws")
    _settle(srv, 1.0)
    fresh: Any = _rss(srv)  # warm: until the workers' imports are done (RSS steady 1 s)
    for _ in range(30):
        time.sleep(1.0)
        now = _rss(srv)
        steady = abs(now[0] + now[1] - fresh[0] - fresh[1]) < MB
        fresh = now
        if steady:
            break
    fresh, fresh_w, nw = fresh
    t0 = time.perf_counter()

    def create(k: int) -> str:
        r = httpx.post(f"{srv.url}/api/games", json={"seed": 1000 + k}, timeout=120)
        assert r.status_code == 201, r.text
        return r.json()["id"]

    with ThreadPoolExecutor(clients) as pool:  # clients at once: the 2 cores' workers busy
        ids = list(pool.map(create, range(games)))
        created = time.perf_counter() - t0
        received = _watch_once(f"{ws}/api/games/{ids[0]}/stream")
        first = _rss(srv)
        received += sum(pool.map(lambda gid: _watch_once(f"{ws}/api/games/{gid}/stream"), ids[1:]))
    watched = time.perf_counter() - t0 - created
    _settle(srv, 5.0)
    after, after_w, nw_after = _rss(srv)
    yield figure(
        "hardening.idle_games_rss",
        after / fresh,
        "x fresh",
        target=1.2,
        games=games,
        server_mb=round(after / MB, 1),
        fresh_mb=round(fresh / MB, 1),
        with_workers=round((after + after_w) / (fresh + fresh_w), 3),
        with_workers_mb=round((after + after_w) / MB, 1),
        with_workers_fresh_mb=round((fresh + fresh_w) / MB, 1),
        workers=nw,
        workers_after=nw_after,
        after_one_game_mb=round(first[0] / MB, 1),
        after_one_game_with_workers_mb=round((first[0] + first[1]) / MB, 1),
        create_s=round(created, 1),
        watch_s=round(watched, 1),
        received_mb=round(received / MB, 1),
    )


def _chunked(port: int, total: int) -> int:
    chunk = b"x" * MB
    with socket.create_connection(("127.0.0.1", port), timeout=60) as s:
        s.sendall(
            b"POST /api/games HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n"
        )
        try:
            for _ in range(total // MB):
                s.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
            s.sendall(b"0\r\n\r\n")
        except OSError:
            pass
        return int(s.recv(4096).split(b" ")[1])


def _body_rss(srv):
    pid = srv.proc.pid
    idle = _status(pid, "VmRSS")
    statuses: list[int] = []
    threads = [
        threading.Thread(target=lambda: statuses.append(_chunked(srv.port, 100 * MB))) for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    peak = _status(pid, "VmHWM")
    yield figure(
        "hardening.body_rss",
        peak / idle,
        "x idle",
        target=1.1,
        peak_mb=round(peak / MB, 1),
        idle_mb=round(idle / MB, 1),
        statuses=statuses,
    )


def _established(srv) -> int:
    return sum(
        1
        for c in psutil.Process(srv.proc.pid).net_connections("tcp")
        if c.status == psutil.CONN_ESTABLISHED and c.laddr and c.laddr.port == srv.port
    )


def _silent_sockets(srv):
    wait = Limits().header_timeout + 2.0
    socks = [socket.create_connection(("127.0.0.1", srv.port)) for _ in range(300)]
    for i, s in enumerate(socks):
        if i % 2:
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
    time.sleep(0.5)
    opened = _established(srv)
    time.sleep(wait - 0.5)
    left = _established(srv)
    for s in socks:
        s.close()
    yield figure("hardening.silent_sockets", left, "sockets", target=0, after_s=wait, open_at_start=opened)


def _replay_flood(srv):
    g = _played(srv.url)
    ws = connect(srv.url.replace("http", "ws") + f"/api/games/{g['id']}/stream", max_size=None)
    samples: list[float] = []
    stop = threading.Event()

    def probe():
        with httpx.Client() as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                c.get(f"{srv.url}/healthz")
                samples.append(time.perf_counter() - t0)
                time.sleep(0.01)

    t = threading.Thread(target=probe)
    t.start()
    sent, t0 = 0, time.perf_counter()
    msg = json.dumps({"type": "replay", "turn": 0})
    try:
        for _ in range(10_000):
            ws.send(msg)
            sent += 1
    except Exception:  # closed by the server past the rate limit
        pass
    flood = time.perf_counter() - t0
    time.sleep(3.0)
    stop.set()
    t.join()
    ws.close()
    samples.sort()
    p99 = samples[min(len(samples) - 1, int(0.99 * len(samples)))]
    yield figure(
        "hardening.healthz.p99",
        1e3 * p99,
        "ms",
        target=50,
        samples=len(samples),
        messages_sent=sent,
        flood_s=round(flood, 2),
    )


def _played(url: str) -> dict:
    for seed in range(1, 11):
        g = httpx.post(f"{url}/api/games", json={"seed": seed}, timeout=60).json()
        r = httpx.post(
            f"{url}/api/games/{g['id']}/moves", timeout=120, headers={"Authorization": f"Bearer {g['token']}"}
        )
        if r.status_code == 200 and r.json().get("frames", 1):
            return g
    return g


def _moves(url: str, seed: int, turns: int) -> tuple[list[float], list[dict]]:
    """A default game of `seed` played for at most `turns` turns, as a user's client plays it
    (POST the move, GET the game): each turn's wall time and record (without its timings)."""

    g = httpx.post(f"{url}/api/games", json={"seed": seed}, timeout=60).json()
    times, records = [], []
    with httpx.Client(timeout=300) as c:
        for _ in range(turns):
            t0 = time.perf_counter()
            r = c.post(f"{url}/api/games/{g['id']}/moves", headers={"Authorization": f"Bearer {g['token']}"})
            times.append(time.perf_counter() - t0)
            if r.status_code != 200:
                records.append({"status": r.status_code})
                break
            records.append({k: v for k, v in r.json().items() if k != "timings_ms"})
            if c.get(f"{url}/api/games/{g['id']}").json()["state"]["status"] != "playing":
                break
    return times, records


class _HeavyPlayers:
    """`n` clients playing games at the largest allowed options without pause, which can be
    paused (`pause` returns once none of their turns is computing) and resumed (`resume`
    returns once all `n` are computing one)."""

    def __init__(self, url: str, n: int = 2):
        self.url, self.n = url, n
        self.go, self.stop = threading.Event(), threading.Event()
        self.busy = 0
        self.lock = threading.Condition()
        self.times: list[float] = []
        self.threads = [threading.Thread(target=self._play, args=(500 + k,), daemon=True) for k in range(n)]
        for t in self.threads:
            t.start()

    def _play(self, seed: int) -> None:
        with httpx.Client(timeout=300) as c:
            while not self.stop.is_set():
                g = c.post(f"{self.url}/api/games", json={"seed": seed, **HEAVY}).json()
                seed += 100
                while not self.stop.is_set():
                    if not self.go.wait(0.2):
                        continue
                    with self.lock:
                        self.busy += 1
                        self.lock.notify_all()
                    try:
                        t0 = time.perf_counter()
                        r = c.post(
                            f"{self.url}/api/games/{g['id']}/moves",
                            headers={"Authorization": f"Bearer {g['token']}"},
                        )
                        self.times.append(time.perf_counter() - t0)
                    finally:
                        with self.lock:
                            self.busy -= 1
                            self.lock.notify_all()
                    if (
                        r.status_code != 200
                        or c.get(f"{self.url}/api/games/{g['id']}").json()["state"]["status"] != "playing"
                    ):
                        break

    def resume(self) -> None:
        self.go.set()
        with self.lock:
            self.lock.wait_for(lambda: self.busy >= self.n, timeout=30)

    def pause(self) -> None:
        self.go.clear()
        with self.lock:
            self.lock.wait_for(lambda: self.busy == 0, timeout=300)

    def close(self) -> None:
        self.stop.set()
        self.go.set()
        for t in self.threads:
            t.join()


def _p95(xs: list[float]) -> float:
    """The 95th percentile, interpolated between the samples around it."""
    xs = sorted(xs)
    k = 0.95 * (len(xs) - 1)
    lo = int(k)
    return xs[lo] if lo + 1 >= len(xs) else xs[lo] + (k - lo) * (xs[lo + 1] - xs[lo])


def _turn_ratio(srv, turns: int = TURNS, per_game: int = 8):
    """Default games' turns alone and next to two heavy games, interleaved game by game (seed
    41, 42, ... played alone, then again while the heavy games play), so that a load from
    outside the bench falls on both sides alike. The same seed plays the same moves: the records
    must match, and the ratio of each turn's two times is reported too."""
    heavy = _HeavyPlayers(srv.url, 2)
    alone: list[float] = []
    crowded: list[float] = []
    same, seed = True, 41
    try:
        while len(alone) < turns and seed < 61:
            heavy.pause()
            t_alone, r_alone = _moves(srv.url, seed, per_game)
            heavy.resume()
            t_crowd, r_crowd = _moves(srv.url, seed, len(t_alone))
            same = same and r_alone == r_crowd
            alone += t_alone
            crowded += t_crowd
            seed += 1
    finally:
        heavy.close()
    pairs = sorted(c / a for a, c in zip(alone, crowded))
    yield figure(
        "hardening.turn.p95",
        _p95(crowded),
        "s",
        "alone",
        _p95(alone),
        target=1.5,
        turns=len(crowded),
        games=seed - 41,
        same_records=same,
        per_turn_ratio_median=round(statistics.median(pairs), 2),
        alone_s=[round(x, 2) for x in alone],
        crowded_s=[round(x, 2) for x in crowded],
        heavy_turns=len(heavy.times),
        heavy_turn_median_s=round(statistics.median(heavy.times), 2) if heavy.times else None,
    )


def _worker_pids(srv) -> set[int]:
    return {
        p.pid for p in psutil.Process(srv.proc.pid).children(recursive=True) if "python" in (p.name() or "")
    }


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _worker_freed(srv):
    g = httpx.post(f"{srv.url}/api/games", json={"seed": 7, **HEAVY}, timeout=60).json()
    for _ in range(5):
        before = _worker_pids(srv)
        r = httpx.post(
            f"{srv.url}/api/games/{g['id']}/moves",
            timeout=60,
            headers={"Authorization": f"Bearer {g['token']}"},
        )
        if r.status_code != 504:
            continue
        t0 = time.perf_counter()
        while not any(_gone(p) for p in before) and time.perf_counter() - t0 < 10:
            time.sleep(0.005)
        freed = time.perf_counter() - t0
        yield figure(
            "hardening.worker_freed",
            freed,
            "s",
            target=1.0,
            killed=sum(_gone(p) for p in before),
            timeout_s=0.5,
        )
        return
    yield figure("hardening.worker_freed", None, "s", target=1.0, note="no turn timed out")


def _orphans(srv):
    httpx.post(f"{srv.url}/api/games", json={"seed": 1}, timeout=60)
    workers = _worker_pids(srv)
    os.kill(srv.proc.pid, signal.SIGKILL)  # the server alone, as an OOM kill would
    srv.proc.wait(10)
    time.sleep(5.0)
    alive = [
        p for p in workers if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
    ]
    for p in alive:
        os.kill(p, signal.SIGKILL)
    yield figure("hardening.orphans", len(alive), "processes", target=0, workers=len(workers))
