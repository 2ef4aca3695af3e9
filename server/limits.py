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
    max_body: int = 64 * 1024          # bytes in one request body
    ws_rate: float = 20.0              # messages per second one viewer may send (sustained)
    ws_burst: int = 40                 # messages one viewer may send at once
    frame_budget: float = 100.0        # motion_rate / speed of a game (default game: 50)
    posture_budget: int = 66           # max_candidates * (1 + max_respins) (default game: 33)


# (option, field, type, help) -- the help names the default
OPTIONS = [
    ("--max-body", "max_body", int, "largest request body in bytes; a larger one gets 413 "
                                    "before it is read (default {})"),
    ("--ws-rate", "ws_rate", float, "messages per second one viewer may send on a game's "
                                    "stream; beyond it the stream is closed with code 1008 "
                                    "(default {})"),
    ("--ws-burst", "ws_burst", int, "messages one viewer may send at once above --ws-rate "
                                    "(default {})"),
    ("--frame-budget", "frame_budget", float, "largest motion_rate / speed of a new game: the "
                                              "frames a move computes (default {}; the default "
                                              "game has 50)"),
    ("--posture-budget", "posture_budget", int, "largest max_candidates * (1 + max_respins) of "
                                                "a new game: the postures a turn may try "
                                                "(default {}; the default game has 33)"),
]


def add_arguments(parser) -> None:
    defaults = Limits()
    for option, name, typ, text in OPTIONS:
        parser.add_argument(option, dest=name, type=typ, default=getattr(defaults, name),
                            help=text.format(getattr(defaults, name)))


def from_args(args) -> Limits:
    """The limits given on the command line; ValueError naming the option if one is out of range."""
    values = {f.name: getattr(args, f.name) for f in fields(Limits) if hasattr(args, f.name)}
    for option, name, _typ, _text in OPTIONS:
        if name in values and not values[name] > 0:
            raise ValueError(f"{option} must be > 0")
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
