"""The `service` section's figures of issue 14: the service on PostgreSQL, Redis and Celery
workers, all on this machine (real servers in temporary directories, server/backing.py).

- `service.moves_per_minute.workers1` / `.workers2`: turns per minute of 4 concurrent scripted
  games through one replica (the same 32 turns each time), with one and with two worker
  processes;
- `service.turn_overhead.p50`: a turn's wall time seen by the player minus the turn's own time in
  the worker process (its Server-Timing `compute`): lock, queue, load, record, reply; nobody
  watching, one turn at a time;
- `api.state.p99`: GET /api/games/{id} on a replica while 4 turns compute (4 worker processes);
- `service.stream.fanout`: frames per second each of 50 watchers (25 on each of two replicas)
  receives while a move plays (the least-squares rate of its frames' arrival times, with its
  standard error); the lowest over the watchers is the figure, and `full_rate` the judgement
  whether every watcher got every frame at the motion's rate within its measurement error
  (server/bench/fanout.py: the motion's rate is the ceiling, so the lowest estimate of 50
  lies below it by its jitter);
- and what docs/scaling.md builds on: CPU seconds per turn (p50/p95, the workers' own
  process_time), memory per worker process, bytes published per move and received per watcher,
  database bytes per move.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import queue
import statistics
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import psutil
import psycopg
import redis as redis_mod

from planner.bench import figure
from server.backing import BackingPostgres, BackingRedis
from server.bench import fanout
from server.bench.sessions import run_sessions
from server.process import LiveServer, LiveWorker
from server.pubsub import channel_name

GAMES = 4
TURNS_PER_GAME = 8
WATCHERS = 50
OVERHEAD_TURNS = 24


def missing() -> str | None:
    for mod in ("psycopg", "redis", "celery"):
        try:
            __import__(mod)
        except ImportError:
            return f"{mod} is not installed (pip install -e '.[scale]')"
    return BackingPostgres.missing() or BackingRedis.missing()


def run():
    why = missing()
    if why:
        yield {"name": "service.cluster", "skipped": why}
        return

    with (
        tempfile.TemporaryDirectory(prefix="twister-bench-") as tmp,
        BackingPostgres() as pg,
        BackingRedis() as redis,
    ):
        rates = {}
        for n in (1, 2):
            with _Cluster(pg, redis, Path(tmp), replicas=1, workers=n) as c:
                fig = _moves_per_minute(c, n)
                rates[n] = fig["value"]
                yield fig
        yield figure(
            "service.moves_per_minute.ratio",
            rates[2] / rates[1],
            "x",
            baseline="issue target",
            baseline_value=1.6,
        )
        # workers niced as a machine running replicas next to them should: the API first
        with _Cluster(pg, redis, Path(tmp), replicas=2, workers=2, concurrency=2, nice=10) as c:
            yield from _overhead(c)
            yield from _state_latency(c)
            yield from _fanout(c, redis)
            yield from _worker_memory(c)
            yield from _load_per_turn(c, pg, redis)
        yield from _db_bytes(pg)


class _Cluster:
    def __init__(
        self, pg, redis, tmp: Path, replicas: int, workers: int, concurrency: int = 1, nice: int = 0
    ):
        self.pg, self.redis, self.tmp, self.nice = pg, redis, tmp, nice
        self.n_replicas, self.n_workers, self.concurrency = replicas, workers, concurrency

    def __enter__(self):
        self.workers = [
            LiveWorker(
                self.pg.url,
                self.redis.url,
                self.concurrency,
                self.tmp / f"w{k}.log",
                options=["--nice", str(self.nice)],
            ).start()
            for k in range(self.n_workers)
        ]
        self.replicas = [
            LiveServer(
                self.pg.url, workers=1, log_path=self.tmp / f"r{k}.log", options=["--broker", self.redis.url]
            ).start()
            for k in range(self.n_replicas)
        ]
        want = self.n_workers * self.concurrency
        deadline = time.time() + 180
        while _get(self.replicas[0].url + "/healthz")[0]["workers"]["alive"] < want:
            if time.time() > deadline:
                raise RuntimeError("the workers did not come up")
            time.sleep(0.2)
        time.sleep(16)  # heartbeats of the previous run's processes have expired
        self.urls = [r.url for r in self.replicas]
        return self

    def __exit__(self, *exc):
        for p in (*self.replicas, *self.workers):
            p.stop()


def _get(url: str):
    with urllib.request.urlopen(url, timeout=60) as r:
        return json.loads(r.read()), r.headers


def _post(url: str, body=None, token: str | None = None):
    """(status, JSON body, headers)."""
    data = json.dumps(body).encode() if body is not None else None
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    req = urllib.request.Request(url, data=data, method="POST", headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=300) as r:
            return r.status, json.loads(r.read()), r.headers
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"null"), exc.headers


def _new_game(url: str, seed: int) -> dict:
    return _post(url + "/api/games", {"seed": seed})[1]


def _server_timing(headers) -> dict[str, float]:
    out = {}
    for part in (headers.get("Server-Timing") or "").split(","):
        name, _, dur = part.strip().partition(";dur=")
        if dur:
            out[name] = float(dur)
    return out


def _moves_per_minute(c: _Cluster, n: int):
    """The same work for every worker count: GAMES games of seeds fixed, TURNS_PER_GAME turns
    each (a game that ends is followed by the next seed), played concurrently; turns per minute
    of the whole. Games replay exactly, so both counts compute the same turns."""
    url = c.urls[0]
    errors, cpu = [0] * GAMES, []

    def session(k: int) -> None:
        seed = 1000 + 100 * k
        g = _new_game(url, seed)
        done = 0
        while done < TURNS_PER_GAME:
            status, rec, headers = _post(f"{url}/api/games/{g['id']}/moves", None, g["token"])
            if status == 200:
                done += 1
                cpu.append(_server_timing(headers).get("cpu", float("nan")) / 1e3)
            else:
                errors[k] += 1
            if status != 200 or rec.get("outcome") == "fell":
                seed += 1
                g = _new_game(url, seed)

    seconds = run_sessions(session, GAMES)
    cpu.sort()
    return figure(
        f"service.moves_per_minute.workers{n}",
        len(cpu) / (seconds / 60.0),
        "moves/min",
        games=GAMES,
        worker_processes=n,
        turns=len(cpu),
        seconds=seconds,
        errors=sum(errors),
        cpu_s_total=sum(cpu),
        cpu_s_per_turn_p50=_pick(cpu, 0.5),
        cpu_s_per_turn_p95=_pick(cpu, 0.95),
        load_average=[round(x, 2) for x in os.getloadavg()],
    )


def _pick(xs: list[float], q: float):
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else None


def _overhead(c: _Cluster):
    url = c.urls[0]
    over, compute, cpu, walls, plays, parts = [], [], [], [], [], []  # type: ignore[var-annotated]
    seed = 500
    g = _new_game(url, seed)
    while len(over) < OVERHEAD_TURNS:
        t0 = time.perf_counter()
        status, rec, headers = _post(f"{url}/api/games/{g['id']}/moves", None, g["token"])
        wall = 1e3 * (time.perf_counter() - t0)
        if status == 200:
            st = _server_timing(headers)
            over.append(wall - st["compute"])
            parts.append(st)
            compute.append(st["compute"])
            cpu.append(st["cpu"])
            walls.append(wall)
            motion = _get(f"{url}/api/games/{g['id']}/moves/{rec['turn']}/motion")[0]
            plays.append(len(motion["q"]) / motion["rate"] if motion["q"] else 0.0)
        if status != 200 or rec.get("outcome") == "fell":
            seed += 1
            g = _new_game(url, seed)
    over.sort()
    cpu.sort()
    yield figure(
        "service.turn_overhead.p50",
        statistics.median(over),
        "ms",
        baseline="issue target",
        baseline_value=30.0,
        p95=_pick(over, 0.95),
        turns=len(over),
        compute_ms_p50=statistics.median(compute),
        **{f"{k}_ms_p50": statistics.median(p[k] for p in parts) for k in ("queue", "load", "record")},
        wall_ms_p50=statistics.median(walls),
    )
    # a browser player spins again once the move has played: a turn lasts its wall time plus
    # its playback (no thinking time counted: an upper bound)
    per_turn = statistics.fmean(walls) / 1e3 + statistics.fmean(plays)
    yield figure(
        "service.browser_turns_per_game_minute",
        60.0 / per_turn,
        "turns/min",
        wall_s_mean=statistics.fmean(walls) / 1e3,
        playback_s_mean=statistics.fmean(plays),
    )
    yield figure(
        "service.cpu_per_turn.p50",
        _pick(cpu, 0.5) / 1e3,
        "CPU-s",
        p95=_pick(cpu, 0.95) / 1e3,
        mean=statistics.fmean(cpu) / 1e3,
        turns=len(cpu),
    )


def _state_latency(c: _Cluster):
    url = c.urls[1]
    games = [_new_game(c.urls[0], 40 + k) for k in range(4)]
    samples: list[float] = []
    rounds = 0
    deadline = time.time() + 60
    while len(samples) < 400 and time.time() < deadline:
        live = [g for g in games if _get(f"{url}/api/games/{g['id']}")[0]["state"]["status"] == "playing"]
        if len(live) < 4:
            games = [_new_game(c.urls[0], 400 + 4 * rounds + k) for k in range(4)]
            rounds += 1
            continue
        threads = [
            threading.Thread(target=_post, args=(f"{c.urls[0]}/api/games/{g['id']}/moves", None, g["token"]))
            for g in live
        ]
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            states = [_get(f"{url}/api/games/{g['id']}")[0] for g in live]
            if sum(s["computing"] is not None and "worker" in s["computing"] for s in states) < 4:
                time.sleep(0.005)  # counted only while all four compute on a worker
                continue
            t0 = time.perf_counter()
            _get(f"{url}/api/games/{live[0]['id']}")
            samples.append(1e3 * (time.perf_counter() - t0))
        for t in threads:
            t.join()
        rounds += 1
    samples.sort()
    yield figure(
        "api.state.p99",
        _pick(samples, 0.99) or float("nan"),
        "ms",
        baseline="interactive page budget",
        baseline_value=50.0,
        samples=len(samples),
        p50=statistics.median(samples) if samples else None,
        setup="2 replicas, 2 workers x 2 processes, 4 turns computing",
    )


def _fanout(c: _Cluster, redis):
    """One move played while 50 viewers watch on two replicas; the rate at which each receives
    its frames, and the bytes Redis carried for it (counted by a subscriber of our own). The
    figure is the lowest watcher's least-squares rate, with the judgement whether every watcher
    got the move at the motion's full rate (complete, within its measurement error of the
    motion's rate, the error small enough to tell): the motion's rate is the ceiling, so
    `min >= 50` alone would fail a perfect stream on its estimate's jitter
    (server/bench/fanout.py says why and what was measured)."""
    for seed in range(60, 80):
        g = _new_game(c.urls[0], seed)
        got = _watch_one_move(c, g, redis)
        if got is not None:
            break
    else:
        yield figure("service.stream.fanout", float("nan"), "fps", note="no move with frames")
        return
    frames, rate, out, published = got
    ds = [fanout.Delivery.of(stamps, rate) for stamps, _b, _r in out]
    fps = [d.rate if math.isfinite(d.rate) else 0.0 for d in ds]  # under 3 frames: no stream
    span_fps = [(len(s) - 1) / (s[-1] - s[0]) if len(s) > 1 else 0.0 for s, _b, _r in out]
    yield figure(
        "service.stream.fanout",
        min(fps),
        "fps",
        baseline="issue target",
        baseline_value=50.0,
        watchers=len(ds),
        replicas=len(c.urls),
        frames=frames,
        motion_rate=rate,
        median_fps=statistics.median(fps),
        max_fps=max(fps),
        fps_se_median=statistics.median(d.se for d in ds),
        fps_se_max=max(d.se for d in ds),
        frames_received_min=min(d.frames for d in ds),
        # the judgement (fanout.judge): full_rate and, when not, why_not; frames_missing_max;
        # z_lowest / z_highest, the watchers' (rate - motion_rate) / se; one_frame_fps
        **fanout.judge(ds, frames, rate),
        drift_ms_max=max(d.drift_ms for d in ds),
        drift_ms_median=statistics.median(d.drift_ms for d in ds),
        late_ms_max=max(d.late_ms_max for d in ds),
        # what this figure was once (first to last frame: two arrivals' lateness)
        span_fps_min=min(span_fps),
        span_fps_median=statistics.median(span_fps),
    )
    yield figure(
        "service.stream.bytes_per_move",
        published,
        "bytes",
        note="published on Redis once per move (view: overlay, frames, final pose)",
        per_watcher_bytes=statistics.median(b for _s, b, _r in out),
    )


def _watch_one_move(c: _Cluster, g: dict, redis):
    """(frames of the motion, its rate, each watcher's (frame arrival times, bytes, rate),
    bytes published), or None when the move had no frames. The watchers run
    fanout.WATCHERS_PER_PROCESS to a process, the processes spread over the replicas; the
    motion's length is read once the playback is over, so that the bench's own request does
    not share the replica's loop and the machine with the frames it measures."""
    sub = redis_mod.Redis.from_url(redis.url).pubsub()
    sub.subscribe(channel_name(g["id"]))
    ctx = multiprocessing.get_context("spawn")
    ready, results = ctx.Queue(), ctx.Queue()
    n_procs = WATCHERS // fanout.WATCHERS_PER_PROCESS
    procs = [
        ctx.Process(
            target=fanout.watchers,
            args=(c.urls[k % len(c.urls)], g["id"], fanout.WATCHERS_PER_PROCESS, ready, results),
            daemon=True,
        )
        for k in range(n_procs)
    ]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get(timeout=120)
    status, rec, _h = _post(f"{c.urls[0]}/api/games/{g['id']}/moves", None, g["token"])
    out, lost = [], 0
    if status == 200:
        for _ in procs:
            try:  # a move plays in seconds; once one process has waited in vain, the rest not
                out += results.get(timeout=1 if lost else 30)
            except queue.Empty:  # no playback: a move without frames, or a stream that lost it
                lost += 1
    for p in procs:
        p.kill()
        p.join(5)
    published = 0
    while (msg := sub.get_message(timeout=0.5)) is not None:
        if msg["type"] == "message":
            published += len(msg["data"])
    sub.close()
    if status != 200:
        return None
    motion = _get(f"{c.urls[0]}/api/games/{g['id']}/moves/{rec['turn']}/motion")[0]
    if not motion["q"]:
        return None
    # watchers whose playback never ended received nothing here: every frame missing
    out += [([], 0, motion["rate"])] * (lost * fanout.WATCHERS_PER_PROCESS)
    return len(motion["q"]), float(motion["rate"]), out, published


def _worker_memory(c: _Cluster):
    rss, pss = [], []
    for w in c.workers:
        for pid in w.children():
            info = psutil.Process(pid).memory_full_info()
            rss.append(info.rss / 2**20)
            pss.append(info.pss / 2**20)
    yield figure(
        "service.worker_memory.rss",
        statistics.median(rss),
        "MiB",
        pss_median=statistics.median(pss),
        processes=len(rss),
        note="pss: the process's share, pages shared with its forking parent divided",
    )


def _db_bytes(pg):
    with psycopg.connect(pg.url) as conn:
        moves = conn.execute("SELECT count(*) FROM moves").fetchone()[0]
        size = conn.execute(
            "SELECT pg_total_relation_size('moves') + pg_total_relation_size('games')"
        ).fetchone()[0]
        games = conn.execute("SELECT count(*) FROM games").fetchone()[0]
    yield figure(
        "service.db_bytes_per_move",
        size / max(1, moves),
        "bytes",
        moves=moves,
        games=games,
        note="tables moves+games with indexes and TOAST, over moves",
    )


def _load_per_turn(c: _Cluster, pg, redis, turns: int = 12):
    """Database transactions and rows, Redis commands, per turn, counted by the servers
    themselves (pg_stat_database, INFO commandstats) over `turns` sequential turns with nobody
    watching. Includes the workers' heartbeats and Celery's own polling over that time."""

    r = redis_mod.Redis.from_url(redis.url)
    url = c.urls[0]
    g = _new_game(url, 700)
    with psycopg.connect(pg.url, autocommit=True) as conn:

        def db_stats():
            return conn.execute(
                "SELECT xact_commit, tup_inserted, tup_updated, tup_fetched"
                " FROM pg_stat_database WHERE datname = current_database()"
            ).fetchone()

        conn.execute("SELECT pg_stat_clear_snapshot()")
        before = db_stats()
        r.config_resetstat()
        t0, done = time.time(), 0
        while done < turns:
            status, rec, _h = _post(f"{url}/api/games/{g['id']}/moves", None, g["token"])
            done += status == 200
            if status != 200 or rec.get("outcome") == "fell":
                g = _new_game(url, 701 + done)
        seconds = time.time() - t0
        time.sleep(0.6)  # pg_stat_database is updated at most every 500 ms
        conn.execute("SELECT pg_stat_clear_snapshot()")
        after = db_stats()
    calls = {k.removeprefix("cmdstat_"): v["calls"] for k, v in r.info("commandstats").items()}
    calls.pop("info", None)
    calls.pop("config|resetstat", None)
    d = [(b - a) / turns for a, b in zip(before, after, strict=True)]
    yield figure(
        "service.db_per_turn.transactions",
        d[0],
        "commits/turn",
        rows_inserted=d[1],
        rows_updated=d[2],
        rows_fetched=d[3],
        turns=turns,
        seconds=seconds,
        note="includes the replica's game reads of the request and game creations",
    )
    yield figure(
        "service.redis_per_turn.commands",
        sum(calls.values()) / turns,
        "commands/turn",
        by_command={k: round(v / turns, 2) for k, v in sorted(calls.items())},
        turns=turns,
        seconds=seconds,
        note="includes heartbeats and Celery's polling during those seconds",
    )
