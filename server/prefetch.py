"""Each game's next spin, computed while its last move plays.

A spin's outcome is a function of the game's state alone: the spinner's generator lives in
the state, and the planner never looks at the clock. So once a move is recorded (or a viewer
joins a game), its next spin can be computed at once, in a worker of its own, while the viewers
watch the move: a Talos move plays for 3 to 8 s and its turn takes 0.3 to 1.5 s to compute.
When the player to move then spins -- an empty move request, or one asking for the default
style -- the service takes that result (waiting for it if it is still computing) instead of
computing the same turn again. Any other request (a chosen limb or dot, a style, a respin) is
computed as before. What a turn gives never changes: the same function on the same state;
the record's `timings_ms` are still those of its computation.

The prefetch worker runs at `Limits.prefetch_nice`, so that under load it takes only the CPU
the turns being waited for leave; the one a player is waiting for is brought back to
niceness 0 for the rest of its computation, where the system allows it.

Only for games someone watches (the page: a live channel is open; a script's turns are
computed when asked, so nothing is computed in vain for it, and a game's next spin is dropped
when its last viewer leaves), for the embedded store (no other replica plays the game) and for
games whose turns cost no more than the default game's (server/budget.py).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import json
import logging
import os
import signal
from dataclasses import dataclass

log = logging.getLogger("twister.server")

CAPACITY = 16  # games whose next spin is kept (the oldest dropped first)
# s after a move is recorded before its next spin starts computing: its first frames are
# being packed, sent and drawn then, and the page's time from result to first frame must not
# share the CPU with it (a move plays for 3 s at least, so nothing is lost)
DELAY = 0.5


def _digest(state: dict) -> str:
    return hashlib.sha1(json.dumps(state, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass(eq=False)
class _Entry:
    turn: int
    digest: str
    state: dict
    task: asyncio.Task | None = None
    started: bool = False
    dropped: bool = False

    def done(self) -> bool:
        return self.task is not None and self.task.done()


class Prefetch:
    """Next spins by game. `run(state)`: an awaitable computing the spin (the prefetch pool's
    _play_turn); `pids()`: the processes it may run in (to bring one back to niceness 0)."""

    def __init__(self, run, pids=list, nice: int = 0, enabled: bool = True, delay: float = DELAY):
        self._run = run
        self.delay = delay
        self._pids = pids
        self.nice = nice
        self.enabled = enabled
        self._entries: collections.OrderedDict[str, _Entry] = collections.OrderedDict()
        self._lock = asyncio.Lock()  # one spin computing at a time: the pool has one worker
        self.stats = {"started": 0, "used": 0, "dropped": 0}
        self._pauses = 0  # turns computing at a request (see paused)
        self._waiting = 0  # requests waiting for a spin computed ahead (see awaited)
        self._stopped = False

    def start(self, game_id: str, state: dict) -> None:
        """Compute the next spin of `state` now, replacing any the game had for an earlier
        turn (one for this turn or a later one is kept: a viewer joining with the state it
        read must not replace the spin of a move recorded meanwhile)."""
        if not self.enabled or state.get("status") != "playing":
            self.drop(game_id)
            return
        held = self._entries.get(game_id)
        if held is not None and held.turn >= int(state["turn"]) and not held.dropped:
            return
        self.drop(game_id)
        entry = _Entry(int(state["turn"]), _digest(state), state)
        entry.task = asyncio.create_task(self._compute(entry))
        entry.task.add_done_callback(_quiet)
        self._entries[game_id] = entry
        self.stats["started"] += 1
        while len(self._entries) > CAPACITY:
            _, old = self._entries.popitem(last=False)
            self._discard(old)

    async def _compute(self, entry: _Entry):
        try:
            await asyncio.sleep(self.delay)
            async with self._lock:
                if entry.dropped:
                    return None
                entry.started = True
                return await self._run(entry.state)
        finally:
            self._renice(self.nice)

    def take(self, game_id: str, state: dict) -> asyncio.Task | None:
        """The computation of this state's spin, if one was started for exactly this state
        (and is not still waiting for the worker: then computing it afresh is sooner)."""
        entry = self._entries.pop(game_id, None)
        if entry is None:
            return None
        if entry.turn != state.get("turn") or entry.digest != _digest(state) or not entry.started:
            self._discard(entry)
            return None
        if not entry.done():
            self._renice(0)
        self.stats["used"] += 1
        return entry.task

    def holds(self, game_id: str) -> bool:
        """Whether a next spin of the game is kept (computing, waiting or done)."""
        return game_id in self._entries

    def settled(self) -> bool:
        """Whether every next spin started has finished computing (for tests and benches)."""
        return all(e.done() for e in self._entries.values())

    def drop(self, game_id: str) -> None:
        entry = self._entries.pop(game_id, None)
        if entry is not None:
            self._discard(entry)

    def _discard(self, entry: _Entry) -> None:
        # one still waiting for the worker is cancelled; one computing finishes unread
        # (cancelling it would kill its process, whose replacement costs more)
        entry.dropped = True
        self.stats["dropped"] += 1
        if entry.task is not None and not entry.started:
            entry.task.cancel()

    @contextlib.contextmanager
    def paused(self):
        """While a turn is computed at a player's request: the prefetch worker is stopped
        (SIGSTOP), so that a spin computed ahead in vain -- the player chose a style or a dot --
        never shares the CPU with the turn being waited for; it goes on afterwards. Not
        while a player waits for the prefetch worker's own result (see awaited)."""
        self._pauses += 1
        self._update()
        try:
            yield
        finally:
            self._pauses -= 1
            self._update()

    @contextlib.contextmanager
    def awaited(self):
        """While a player waits for a spin computed ahead: its worker runs, whatever else computes."""
        self._waiting += 1
        self._update()
        try:
            yield
        finally:
            self._waiting -= 1
            self._update()

    def _update(self) -> None:
        stop = self._pauses > 0 and self._waiting == 0
        if stop != self._stopped:
            self._stopped = stop
            for pid in self._pids():
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGSTOP if stop else signal.SIGCONT)

    def _renice(self, nice: int) -> None:
        for pid in self._pids():
            with contextlib.suppress(OSError):  # lowering it needs the privilege: best effort
                os.setpriority(os.PRIO_PROCESS, pid, nice)

    def close(self) -> None:
        for game_id in list(self._entries):
            entry = self._entries.pop(game_id)
            entry.dropped = True
            if entry.task is not None:
                entry.task.cancel()


def _quiet(task: asyncio.Task) -> None:
    """A prefetch's failure is only logged: the spin, when asked for, is computed as usual."""
    if not task.cancelled() and task.exception() is not None:
        log.info("a prefetched spin failed: %s", task.exception())
