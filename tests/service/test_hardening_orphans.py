"""Issue 12, defect 2: worker processes die with their server, and a server starting on a
database reaps the workers a crashed predecessor left (real processes, checked with psutil)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil

from server import reaper
from server.process import LiveServer


def _alive(pids) -> list[int]:
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def test_workers_die_within_5_s_of_their_server_being_killed(tmp_path):
    with LiveServer(tmp_path / "o.sqlite") as srv:
        children = [p.pid for p in psutil.Process(srv.proc.pid).children(recursive=True)]
        assert len(children) >= 3   # two turn workers and the views worker
        os.kill(srv.proc.pid, signal.SIGKILL)   # the server alone, as the OOM killer would
        srv.proc.wait(10)
        deadline = time.time() + 5
        while _alive(children) and time.time() < deadline:
            time.sleep(0.1)
        left = _alive(children)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        assert left == [], f"{len(left)} processes outlived their server"


def test_a_new_server_reaps_the_workers_its_predecessor_listed(tmp_path):
    db = tmp_path / "o.sqlite"
    sleeper = [sys.executable, "-c", "import time; time.sleep(120)"]
    leftover = subprocess.Popen(sleeper, start_new_session=True)
    innocent = subprocess.Popen(sleeper, start_new_session=True)   # a pid reused since
    try:
        reaper.record(f"{db}.workers", [leftover.pid])
        with open(f"{db}.workers", "a") as f:
            f.write(f"{innocent.pid} {reaper.start_time(innocent.pid) + 1}\n")
        with LiveServer(db):
            assert leftover.wait(10) == -signal.SIGKILL
            assert innocent.poll() is None
    finally:
        for p in (leftover, innocent):
            p.kill()
            p.wait()
