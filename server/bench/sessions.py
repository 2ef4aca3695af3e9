"""Concurrent scripted sessions for the service benches (bench.service, bench.service_cluster)."""

from __future__ import annotations

import threading
import time


def run_sessions(session, n: int) -> float:
    """Wall seconds of `session(k)` for k in 0..n-1, each in its own thread, all at once."""
    t0 = time.time()
    threads = [threading.Thread(target=session, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return time.time() - t0
