"""The service's limits: one dataclass, every field a `twister serve` option with its default.

A limit that is hit is answered clearly: 413 for a body too large, 429 with `Retry-After` for
too many requests, a WebSocket close code with a reason for a viewer that floods or reads too
slowly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Limits:
    max_body: int = 64 * 1024  # bytes in one request body
    ws_rate: float = 20.0  # messages per second one viewer may send (sustained)
    ws_burst: int = 40  # messages one viewer may send at once
    frame_budget: float = 100.0  # motion_rate / speed of a game (default game: 50)
    posture_budget: int = 66  # max_candidates * (1 + max_respins) (default game: 33)
    keep_alive: float = 5.0  # seconds an idle kept-alive HTTP connection stays open
    header_timeout: float = 10.0  # seconds a request's headers may take to arrive
    limit_concurrency: int = 1000  # open connections (HTTP and WebSocket), all clients
    client_connections: int = 64  # open connections of one client address
    view_cache_bytes: int = 16 << 20  # bytes of packed move views kept for later viewers
    ws_ping: float = 20.0  # seconds between pings, and for the pong, on a stream
    ws_send_buffer: int = 8 << 20  # bytes waiting for one viewer (its scene alone: 3.3 MB)
    heavy_nice: int = 10  # niceness of the workers computing heavy games' turns
    heavy_workers: int | None = None  # processes computing heavy games' turns (None: --workers)
    prefetch: int = 1  # processes computing each game's next spin while its last move plays (0: off)
    prefetch_nice: int = 5  # their niceness


# (option, field, type, help) -- the help names the default
OPTIONS = [
    (
        "--max-body",
        "max_body",
        int,
        "largest request body in bytes; a larger one gets 413 before it is read (default {})",
    ),
    (
        "--ws-rate",
        "ws_rate",
        float,
        "messages per second one viewer may send on a game's "
        "stream; beyond it the stream is closed with code 1008 "
        "(default {})",
    ),
    ("--ws-burst", "ws_burst", int, "messages one viewer may send at once above --ws-rate (default {})"),
    (
        "--frame-budget",
        "frame_budget",
        float,
        "largest motion_rate / speed of a new game: the "
        "frames a move computes (default {}; the default "
        "game has 50)",
    ),
    (
        "--posture-budget",
        "posture_budget",
        int,
        "largest max_candidates * (1 + max_respins) of "
        "a new game: the postures a turn may try "
        "(default {}; the default game has 33)",
    ),
    (
        "--keep-alive",
        "keep_alive",
        float,
        "seconds an idle kept-alive HTTP connection stays open (default {})",
    ),
    (
        "--header-timeout",
        "header_timeout",
        float,
        "seconds a request's headers may take to "
        "arrive; past them 408 and the connection is "
        "closed (default {})",
    ),
    (
        "--limit-concurrency",
        "limit_concurrency",
        int,
        "open connections, HTTP and WebSocket, of all clients; past it a new one gets 503 (default {})",
    ),
    (
        "--client-connections",
        "client_connections",
        int,
        "open connections, HTTP and "
        "WebSocket, of one client address; past "
        "it a new one gets 429 (default {})",
    ),
    (
        "--view-cache-bytes",
        "view_cache_bytes",
        int,
        "bytes of move views (packed frames) kept "
        "for the next viewer; a default move's is "
        "1.3 MB (default {})",
    ),
    (
        "--ws-ping",
        "ws_ping",
        float,
        "seconds between the server's pings on a game's stream, "
        "and that a viewer has to answer one; one that does not is "
        "disconnected (default {})",
    ),
    (
        "--ws-send-buffer",
        "ws_send_buffer",
        int,
        "bytes waiting to be sent to one viewer; past "
        "them the viewer reads too slowly and its "
        "stream is closed with code 1008 (default {})",
    ),
    (
        "--heavy-nice",
        "heavy_nice",
        int,
        "niceness (1-19) of the worker processes computing the "
        "turns of games whose options cost more than the default "
        "game's, so that they take the CPU other games leave "
        "(default {})",
    ),
    (
        "--heavy-workers",
        "heavy_workers",
        int,
        "worker processes computing the turns of games "
        "whose options cost more than the default game's, "
        "apart from --workers (default: as many as "
        "--workers)",
    ),
    (
        "--prefetch",
        "prefetch",
        int,
        "worker processes computing each game's next spin while its last move "
        "plays, so that a spin answers at once (0: none, 1 at most; default {})",
    ),
    (
        "--prefetch-nice",
        "prefetch_nice",
        int,
        "niceness (1-19) of that process: it takes the CPU the turns being waited for leave (default {})",
    ),
]


def add_arguments(parser) -> None:
    defaults = Limits()
    for option, name, typ, text in OPTIONS:
        parser.add_argument(
            option,
            dest=name,
            type=typ,
            default=getattr(defaults, name),
            help=text.format(getattr(defaults, name)),
        )


def from_args(args) -> Limits:
    """The limits given on the command line; ValueError naming the option if one is out of range."""
    values = {f.name: getattr(args, f.name) for f in fields(Limits) if hasattr(args, f.name)}
    for option, name, _typ, _text in OPTIONS:
        if name == "prefetch":
            continue
        if name in values and values[name] is not None and not values[name] > 0:
            raise ValueError(f"{option} must be > 0")
    if values.get("prefetch", 0) not in (0, 1):
        raise ValueError("--prefetch must be 0 or 1")
    if values.get("prefetch_nice", 1) > 19:
        raise ValueError("--prefetch-nice must be in 1..19")
    if values.get("heavy_nice", 1) > 19:
        raise ValueError("--heavy-nice must be in 1..19")
    if (values.get("heavy_workers") or 1) > 64:
        raise ValueError("--heavy-workers must be in 1..64")
    return Limits(**values)


class RateLimit:
    """Token bucket: `rate` events per second sustained, `burst` at once."""

    def __init__(self, rate: float, burst: int, clock=time.monotonic):
        self.rate, self.burst, self.clock = rate, burst, clock
        self.tokens = float(burst)
        self.stamp = clock()

    def allow(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False
