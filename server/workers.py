"""Turn computation off the event loop.

Turns are CPU-bound Python (Pinocchio, QPs), so they run in worker *processes*: the server's
event loop keeps answering while two turns compute. Two pools: `turns` runs play_turn; `views`
(one small process) does the rest of the heavy lifting -- new games, scene meshes, per-frame
poses, constraint regions -- so that a viewer joining while every turn worker is busy still
gets its scene at once.

Each worker is its own process behind a pipe (not a ProcessPoolExecutor, whose processes share
one fate): a call that is cancelled -- a turn past --turn-timeout -- kills its process at once
and a fresh one takes its place; a process that dies fails only the call it was computing; an
idle one found dead is replaced before it is used. Workers die with their server.

Workers receive and return plain data only. Errors cross the process boundary as tagged
dicts, not exceptions, so nothing depends on an exception class being picklable.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import signal
import traceback

from planner.characters import available_characters, load_character
from planner.game import engine as game
from planner.game.engine import GameInputError, MoveInfeasible as Infeasible
from server import reaper, scene, worker_boot
from server.store import encode

# -- errors seen by the service -----------------------------------------------------------------


class InputError(Exception):
    """The planner rejected the input (planner.game.engine.GameInputError): a 4xx naming the field."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class MoveInfeasible(InputError):
    """A chosen move has no solution (planner.game.engine.MoveInfeasible): 422, the game unchanged."""

    def __init__(
        self, field: str, message: str, reason: str = "", plain: str = "", attempts: list | None = None
    ):
        super().__init__(field, message)
        self.reason, self.plain, self.attempts = reason, plain, list(attempts or [])


class PlannerError(Exception):
    """The planner raised (a bug, not an outcome): the game is left unchanged."""


class WorkerLost(Exception):
    """A worker process died (killed, out of memory); the pool was restarted."""


# -- functions run inside the workers -----------------------------------------------------------


def _serve(conn, preload: tuple[str, ...], nice: int = 0) -> None:
    """A worker's life: answer `(fn, args)` calls on the pipe until it closes. `nice`: the
    niceness it computes at, raised once before anything else (lowering it needs the privilege)."""
    if nice:
        os.nice(nice)
    _init_worker(preload)
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(fn(*args))


def _init_worker(preload: tuple[str, ...]) -> None:
    # Ctrl-C in the terminal goes to the whole process group: let the server shut workers down.

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    for name in preload:
        try:
            load_character(name)
        except Exception:  # a broken character must not keep the pool from starting
            pass


def _guarded(fn, *args, **kwargs):
    try:
        return {"ok": fn(*args, **kwargs)}
    except Infeasible as exc:
        return {
            "infeasible": {
                "field": exc.field,
                "message": exc.message,
                "reason": exc.reason,
                "plain": exc.plain,
                "attempts": exc.attempts,
            }
        }
    except GameInputError as exc:
        return {"input_error": {"field": exc.field, "message": exc.message}}
    except Exception as exc:
        return {"planner_error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=8)}


def _play_turn(state, effector, dot, action, respin=False, style="nearest", view=False):
    """`view`: also pack the move's view (server/scene.py) here, where the motion already is,
    so that a watched move starts playing as soon as its result is stored instead of waiting
    for the views worker (a hop and a queue)."""

    kwargs = {} if action is None else {"action": action}
    if respin:
        kwargs["respin"] = True
    if style != "nearest":
        kwargs["style"] = style
    new_state, record = game.play_turn(state, effector, dot, **kwargs)
    motion = record.get("motion")
    summary = game.move_record_summary(record)
    out = {"state": new_state, "record": summary, "motion_blob": None if not motion else encode(motion)}
    if view:
        me = record["player"]
        out["view"] = _move_view(summary, motion, record["character"], me, new_state["players"][me]["q"])
    return out


def _dot_status(state):
    return game.dot_status(state)


def _new_game(players, seed, options):
    return game.new_game(players, seed, options)


def _characters():
    out = []
    for name in available_characters():
        try:
            ch = load_character(name)
        except Exception as exc:  # a broken TOML is reported, not fatal to the listing
            out.append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
            continue
        out.append(
            {
                "name": name,
                "kind": ch.kind,
                "description": ch.config.get("description", ""),
                "mass": ch.mass,
                "effectors": game.effectors_of(name),
                # the joint carrying each limb's end: its node in the viewer's scene tree
                "effector_joints": {
                    e: ch.model.names[ch.model.frames[ch.effector(e).frame_id].parentJoint]
                    for e in ch.effector_names
                },
                "reference_contacts": list(ch.reference_contacts),
            }
        )
    return {
        "characters": out,
        "options": game.default_options(),
        "option_docs": game.option_docs(),
        "styles": dict(game.STYLES),
    }


def _player_scene(character, index, q):
    return {"objects": scene.player_objects(character, index), "pose": scene.pose_bundle(character, index, q)}


def _static_scene(mat):
    return scene.mat_objects(mat) + scene.camera_messages(mat)


def _move_view(record, motion, character, index, final_q):
    view = scene.move_view(record, motion, character, index)
    if final_q is not None:
        view["final"] = scene.pose_bundle(character, index, final_q)
    return view


# -- the pools, as seen from the event loop -----------------------------------------------------


class _Worker:
    """One worker process and the pipe to it. `call` blocks: it runs in a pool thread."""

    def __init__(self, preload: tuple[str, ...], nice: int = 0):
        # spawn, not fork: the server process has threads (SQLite, uvicorn) that fork would copy
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=worker_boot.serve,
            args=(child, preload, os.getpid(), nice),
            name="twister-worker",
            daemon=True,
        )
        self.process.start()
        child.close()

    @property
    def pid(self) -> int:
        return self.process.pid  # type: ignore[return-value]  # started in __init__: it has a pid

    def alive(self) -> bool:
        return self.process.is_alive()

    def call(self, fn, args) -> dict:
        try:
            self.conn.send((fn, args))
            return self.conn.recv()
        except (EOFError, OSError):
            raise WorkerLost("a worker process died while computing; please retry") from None

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(1.0)


class _Pool:
    """`workers` independent processes. A call takes an idle one; a call that is cancelled (a
    turn timeout) kills its process at once, and a process that died is replaced, so neither
    touches the calls running in the others."""

    def __init__(self, workers: int, preload: tuple[str, ...], on_change=lambda: None, nice: int = 0):
        self.workers = workers
        self.preload = preload
        self.nice = nice  # every process of the pool computes at this niceness
        self.on_change = on_change  # called when a worker starts or is dropped
        self._idle: asyncio.Queue = asyncio.Queue()
        for _ in range(workers):
            self._idle.put_nowait(None)  # None: started on first use
        self._live: set[_Worker] = set()
        self._threads = cf.ThreadPoolExecutor(workers, thread_name_prefix="twister-pool")

    def _start(self) -> _Worker:
        w = _Worker(self.preload, self.nice)
        self._live.add(w)
        self.on_change()
        return w

    def _drop(self, w: _Worker) -> None:
        self._live.discard(w)
        w.kill()
        self.on_change()

    async def run(self, fn, *args):
        w = await self._idle.get()
        keep = None
        try:
            if w is None or not w.alive():  # an idle worker that died: replaced, no 503
                if w is not None:
                    self._drop(w)
                w = self._start()
            loop = asyncio.get_running_loop()
            out = await loop.run_in_executor(self._threads, w.call, _guarded, (fn, *args))
            keep = w
        finally:
            if keep is None and w is not None:  # lost, or cancelled mid-call: free its CPU now
                self._drop(w)
                keep = self._start()
            self._idle.put_nowait(keep)
        if "infeasible" in out:
            raise MoveInfeasible(**out["infeasible"])
        if "input_error" in out:
            raise InputError(**out["input_error"])
        if "planner_error" in out:
            raise PlannerError(out["planner_error"])
        return out["ok"]

    def pids(self) -> list[int]:
        return [w.pid for w in self._live if w.alive()]

    def warm(self) -> None:
        """Start every worker now (each loads the preloaded characters) instead of on first use."""
        for _ in range(self._idle.qsize()):
            w = self._idle.get_nowait()
            self._idle.put_nowait(w or self._start())

    def close(self) -> None:
        for w in list(self._live):
            self._drop(w)
        self._threads.shutdown(wait=False, cancel_futures=True)


class Workers:
    """Three pools: `turns` computes the turns of games that cost no more than the default
    game, `heavy` those of games whose options cost more (server/budget.py: heavy), its
    processes niced by `heavy_nice`, and `views` the rest.

    On a machine with as many cores as turn workers, two games at the largest allowed options
    used to hold every worker and half the CPU each: a default game's turn waited for one of
    their turns to end, then shared a core with it. Now it never waits for a heavy game's turn
    (its pool is its own) and, computing at niceness 0 against their `heavy_nice`, gets nearly
    a whole core (CFS weights 1024 against 110 at nice 10); the heavy games still get every
    cycle nothing cheaper wants. A game has one turn computing at a time (the service's lock),
    so each pool's first-come queue is already fair between games."""

    def __init__(
        self,
        turn_workers: int | None = None,
        preload=("talos", "hyq"),
        pidfile: str | None = None,
        heavy_workers: int | None = None,
        heavy_nice: int = 10,
        heavy=None,
        prefetch_nice: int = 5,
    ):
        """`pidfile`: where the live workers' pids are kept for server/reaper.py. `heavy`:
        options -> bool, whether a game's turns go to the heavy pool (default: budget.heavy
        against the default game's options)."""
        n = turn_workers or max(1, min(4, os.cpu_count() or 1))
        self.pidfile = pidfile
        self._heavy = heavy
        self.turns = _Pool(n, tuple(preload), self._record)
        self.heavy = _Pool(heavy_workers or n, tuple(preload), self._record, nice=heavy_nice)
        self.views = _Pool(1, tuple(preload), self._record)
        # next spins computed ahead (server/prefetch.py), never in the way of a turn waited for
        self.prefetch = _Pool(1, tuple(preload), self._record, nice=prefetch_nice)

    def _record(self) -> None:
        if hasattr(self, "prefetch"):  # the last pool made: every pool is there
            pools = (self.turns, self.heavy, self.views, self.prefetch)
            reaper.record(self.pidfile, [pid for pool in pools for pid in pool.pids()])

    def warm(self, turns: bool = True, prefetch: bool = False) -> None:
        """Start the processes now; `turns` false: only the views pool (turns go to Celery);
        `prefetch`: the next spins' worker too."""
        if turns:
            self.turns.warm()
            self.heavy.warm()
        if prefetch:
            self.prefetch.warm()
        self.views.warm()

    def pool_for(self, options: dict) -> _Pool:
        """The pool that computes the turns of a game with these options."""
        if self._heavy is None:
            from server import budget  # server.budget imports this module

            defaults = game.default_options()
            self._heavy = lambda opts: budget.heavy(opts, defaults)
        return self.heavy if self._heavy(options or {}) else self.turns

    async def play_turn(
        self,
        state: dict,
        effector=None,
        dot=None,
        action=None,
        respin: bool = False,
        style: str = "nearest",
        view: bool = False,
    ) -> dict:
        pool = self.pool_for(state.get("options") or {})
        return await pool.run(_play_turn, state, effector, dot, action, respin, style, view)

    async def prefetch_spin(self, state: dict) -> dict:
        """The spin of `state` (what play_turn(state, view=True) gives), on the prefetch worker."""
        return await self.prefetch.run(_play_turn, state, None, None, None, False, "nearest", True)

    async def dot_status(self, state: dict) -> dict:
        # on the game's turn pool, not the one views worker: a move's playback never waits
        # behind it (0.3-0.7 s for Talos and HyQ)
        pool = self.pool_for(state.get("options") or {})
        return await pool.run(_dot_status, state)

    async def new_game(self, players, seed, options) -> dict:
        return await self.views.run(_new_game, players, seed, options)

    async def characters(self) -> dict:
        return await self.views.run(_characters)

    async def player_scene(self, character: str, index: int, q) -> dict:
        return await self.views.run(_player_scene, character, index, q)

    async def static_scene(self, mat: dict) -> bytes:
        return await self.views.run(_static_scene, mat)

    async def move_view(
        self, record: dict, motion: dict | None, character: str, index: int, final_q=None
    ) -> dict:
        return await self.views.run(_move_view, record, motion, character, index, final_q)

    def close(self) -> None:
        self.turns.close()
        self.heavy.close()
        self.views.close()
        self.prefetch.close()
        if self.pidfile:
            with contextlib.suppress(OSError):
                os.unlink(self.pidfile)
