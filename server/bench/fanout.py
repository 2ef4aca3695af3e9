"""The `service.stream.fanout` figure (issue 14): how each watcher of a move receives its frames,
and the judgement whether that is the motion's full rate.

Each replica paces a move's frames at the motion's rate (50 fps) against an absolute clock
(server/stream.py: `Channel._play`), so 50 fps is the ceiling and a watcher that gets everything
gets exactly 50 on average. "At least 50 fps each" can then only be read as "at the motion's
rate": an estimate of a rate that is exactly 50 comes out below 50 about half of the time, and
the lowest of 50 such estimates nearly always. Measured (21 Dec 2026, the bench's cluster on
2 cores shared with another user's work; 12 moves with every frame's arrival time at every
watcher recorded, and 5 runs of this figure): every watcher got all 195 frames; frames arrive
0-30 ms after their schedule, with stalls of 50-170 ms when the machine is busy, and one
frame's lateness is correlated with the next ~8 frames' (lag-1 correlation 0.5-0.8); one
watcher's least-squares rate has a standard error of 0.004 fps on a quiet machine, 0.01-0.14
at load 1-2, up to 0.21 at load 5; the estimates straddle 50 (49.86-50.49, the median per
move 49.98-50.22), within 2.6 errors of it on a busy machine; on a quieter one, where the
error is small, a few ms more lateness in one part of the move than in another (its first
second, where it was seen) put watchers up to 5.5 errors off, their fitted schedules ending
the move less than a frame (0.05-0.8) off the motion's. The 49.98 this figure once read was
0.02 fps below 50, a tenth of a frame over the move: the estimate's jitter, not a lag of the
service.

So a watcher counts as served at the motion's rate when (`judge`):
- no frame is missing (frames dropped for a slow reader, server/stream.py, are missing here);
- its least-squares rate is the motion's within `Z` standard errors (`rate_fit`: the error
  with the lateness's autocorrelation) or within `R / (n - 1)`, the rate whose fitted
  schedule ends the move one frame period (20 ms) off the motion's: a frame count over a move
  cannot tell less, and structured lateness of a few ms does not add up to that. A stream at
  45 fps, one whose frames fall behind (lateness growing over the move is a slope above the
  schedule's: the same statistic), or one not paced at all fails. `Z` is wide because the
  error is itself estimated from one move's correlated arrivals, so the ratio has heavier
  tails than a normal: simulated at exactly the rate with AR(1) lateness, 0.5 watchers in
  10,000 exceed 5 at correlation 0.7 (3.5 at 0.85), so a move's 50 watchers, were they
  independent, would fail 0.25 % of the time (1.75 % at 0.85; at 4.5 it would be 1.75 % and
  4 %); the real ones share their replica's lateness;
- the measurement can tell: `Z` errors are within `RESOLUTION` of the rate, so a stream 2.5 %
  slow (48.75 fps, 5 frames behind by the end of a 4 s move) cannot pass, however noisy; on a
  machine too loaded for that the figure says so (`why_not`) instead of passing.
The figure's value stays the raw lowest rate; the judgement (`full_rate`, `why_not`) and the
errors go with it.

The watchers run `WATCHERS_PER_PROCESS` to a process (this module imports little: ~40 MB a
process): with 25 to a process the watcher processes stalled 50-100 ms at moments a lone
watcher on the same replica did not (frame 0 60-100 ms later than its; frames 20-30 late by
53-79 ms against its 12-13), the bench's own lag in the figure; with 5 to a process their
lateness follows the lone watcher's.
"""

from __future__ import annotations

import asyncio
import json
import math
import statistics
import time
from dataclasses import dataclass

import numpy as np
from websockets.asyncio.client import connect

WATCHERS_PER_PROCESS = 5
HAC_LAG = 10  # frames: the residual lateness's autocorrelation is gone by ~8 (measured)
Z = 5.0  # standard errors a watcher's rate may be off the motion's (module docstring)
RESOLUTION = 0.025  # Z errors must be within this fraction of the motion's rate


def rate_fit(stamps, lag: int = HAC_LAG) -> tuple[float, float]:
    """(frames per second, its standard error) of arrival times: 1 / the least-squares slope
    of time over frame index. Not (n - 1) / (last - first), which is two arrivals' lateness
    over the span (the first frame goes out at once, the last after a timer wake-up, and
    either can be one stall late).

    The error allows for the lateness of neighbouring frames being correlated (a stall makes
    the next few frames late too; the textbook error, which assumes they are independent, is
    about 0.6 of the real one here): the residuals' autocovariances up to `lag` frames,
    Bartlett-weighted, each estimated from all the frames alike (a stationary lateness, which
    is what a service that keeps its schedule has), so Var(slope) = sum over frame pairs of
    k_i k_j gamma(|i - j|) / Sxx^2; carried to the rate by the delta method (se(rate) =
    se(slope) / slope^2). `lag=0` is the textbook error."""
    t = np.asarray(stamps, dtype=float)
    n = len(t)
    if n < 3:
        return float("nan"), float("nan")
    k = np.arange(n) - (n - 1) / 2
    sxx = float(k @ k)
    slope = float(k @ (t - t.mean())) / sxx
    if not slope > 0:
        return float("nan"), float("nan")
    e = t - t.mean() - slope * k
    var = float(e @ e) / (n - 2) * sxx
    for j in range(1, min(lag, n - 1) + 1):
        gamma = float(e[j:] @ e[:-j]) / (n - 2)
        var += 2 * (1 - j / (lag + 1)) * gamma * float(k[j:] @ k[:-j])
    return 1 / slope, math.sqrt(max(var, 0.0)) / sxx / slope**2


def drift_ms(stamps, rate: float) -> float:
    """How much later than the motion's schedule the last tenth of the frames arrived than the
    first tenth (medians, frame 0 left out): near 0 when the pacing does not drift. Reported
    (robust to a single stall); the judgement's drift test is the fitted slope's, `rate_fit`."""
    late = [t - stamps[0] - k / rate for k, t in enumerate(stamps)][1:]
    tenth = max(1, len(late) // 10)
    return 1e3 * (statistics.median(late[-tenth:]) - statistics.median(late[:tenth]))


@dataclass(frozen=True)
class Delivery:
    """What one watcher received of a move: its frames' arrival times, fitted."""

    frames: int
    rate: float
    se: float
    drift_ms: float
    late_ms_max: float  # the latest frame against the schedule from frame 0

    @classmethod
    def of(cls, stamps, motion_rate: float) -> Delivery:
        rate, se = rate_fit(stamps)
        n = len(stamps)
        late = max((t - stamps[0] - k / motion_rate for k, t in enumerate(stamps)), default=0.0)
        drift = drift_ms(stamps, motion_rate) if n >= 2 else float("nan")
        return cls(n, rate, se, drift, 1e3 * late)


def judge(deliveries: list[Delivery], frames: int, motion_rate: float) -> dict:
    """Whether every watcher got the move at the motion's full rate (module docstring): all
    `frames` frames, a rate within `Z` standard errors or one frame over the move of
    `motion_rate`, an error small enough that a stream `RESOLUTION` off could not pass.
    NaN rates or errors fail."""
    one_frame = motion_rate / max(1, frames - 1)
    missing = [frames - d.frames for d in deliveries]
    zs = [(d.rate - motion_rate) / d.se if d.se > 0 else float("nan") for d in deliveries]
    off = sum(1 for d in deliveries if not abs(d.rate - motion_rate) <= max(Z * d.se, one_frame))
    unresolved = sum(1 for d in deliveries if not Z * d.se <= RESOLUTION * motion_rate)
    incomplete = sum(1 for m in missing if m != 0)
    why = []
    if incomplete:
        why.append(f"{incomplete} watchers missing frames (up to {max(missing)} of {frames})")
    if off:
        why.append(
            f"{off} watchers' rates more than {Z} standard errors and {one_frame:.3f} fps"
            f" (a frame over the move) off {motion_rate}"
        )
    if unresolved:
        why.append(f"{unresolved} watchers' errors too large to tell {RESOLUTION:.1%} off")
    finite = [x for x in zs if math.isfinite(x)]
    return {
        "full_rate": bool(deliveries) and not why,
        "why_not": "; ".join(why) if why else ("no watcher" if not deliveries else None),
        "z_lowest": min(finite) if finite else float("nan"),
        "z_highest": max(finite) if finite else float("nan"),
        "one_frame_fps": one_frame,
        "frames_missing_max": max(missing) if missing else None,
    }


def watchers(url: str, game_id: str, n: int, ready, results) -> None:
    """In its own process: n viewers of the game on one replica, until one playback ends;
    puts the list of (binary messages' arrival times after the playback event, motion rate)."""

    async def main():
        ws_url = url.replace("http", "ws", 1) + f"/api/games/{game_id}/stream"
        sockets = [await connect(ws_url, max_size=None) for _ in range(n)]
        for ws in sockets:
            await _until(ws, "scene")
        ready.put(True)
        out = await asyncio.gather(*(_one_playback(ws) for ws in sockets))
        for ws in sockets:
            await ws.close()
        return out

    results.put(asyncio.run(main()))


async def _until(ws, kind: str) -> None:
    while True:
        msg = await ws.recv()
        if isinstance(msg, str) and json.loads(msg)["type"] == kind:
            return


async def _one_playback(ws):
    """(arrival times of the frames of the playback, bytes received, motion rate). The time is
    taken as the message is handed over, before anything is decoded. The bundle just before
    playback_done is the final pose, not a frame (the cluster's moves have one: a move without
    it would count one frame missing, a failure, not a pass)."""
    stamps, nbytes, playing, rate = [], 0, False, None
    while True:
        msg = await ws.recv()
        t = time.perf_counter()
        nbytes += len(msg)
        if isinstance(msg, bytes):
            if playing:
                stamps.append(t)
            continue
        ev = json.loads(msg)
        if ev["type"] == "playback" and not ev.get("replay"):
            playing, rate = True, ev["rate"]
        elif ev["type"] == "playback_done" and playing:
            return stamps[:-1], nbytes, rate
