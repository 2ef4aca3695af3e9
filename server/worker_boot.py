"""A worker process's first steps, before anything heavy is imported.

A spawned worker imports its target's module before it runs it; server/workers.py brings in
the planner (Pinocchio, coal, numpy), which takes seconds while several workers start at
once. A server killed in those seconds left its workers running until their imports were
done. So the target lives here, with the standard library only: the worker is tied to its
server first (server dies, worker dies), then imports the rest and serves.
"""

from __future__ import annotations

import ctypes
import os
import signal
import threading
import time

PR_SET_PDEATHSIG = 1  # prctl option (Linux): a signal sent to this process when its parent dies
WATCH_PERIOD = 0.5  # s between two checks of the parent (where prctl is not available)


def die_with(parent: int) -> None:
    """A worker never outlives its server: the kernel kills it when the server dies (Linux
    PR_SET_PDEATHSIG), and a thread checks the parent every WATCH_PERIOD everywhere."""

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass

    def watch():
        while os.getppid() == parent:
            time.sleep(WATCH_PERIOD)
        os._exit(1)

    if os.getppid() != parent:  # the server died before the prctl
        os._exit(1)
    threading.Thread(target=watch, name="twister-parent-watch", daemon=True).start()


def serve(conn, preload: tuple[str, ...], parent: int, nice: int = 0) -> None:
    die_with(parent)
    from server import workers  # the planner, at last

    workers._serve(conn, preload, nice)
