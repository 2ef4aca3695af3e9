"""Worker processes a crashed server left behind: listed in a file next to the database, killed
at the next start.

Workers die with their server by themselves (server/workers.py); this covers what that cannot:
a predecessor that ran without it, or a kernel that ignored it. The file holds one `pid start`
line per live worker, `start` being the process's start time in clock ticks since boot
(/proc/PID/stat), so a pid reused since by another process is never killed. Linux only; a no-op
elsewhere.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path


def start_time(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def record(path: str | None, pids) -> None:
    if not path:
        return
    lines = [f"{pid} {start_time(pid)}" for pid in pids if start_time(pid) is not None]
    tmp = f"{path}.tmp"
    try:
        Path(tmp).write_text("".join(line + "\n" for line in lines))
        os.replace(tmp, path)
    except OSError:
        pass  # best effort: the workers die with the server anyway


def reap(path: str | None) -> list[int]:
    """Kill the processes the file lists that are still the ones it recorded; their pids."""
    if not path:
        return []
    try:
        lines = Path(path).read_text().split("\n")
    except OSError:
        return []
    killed = []
    for line in lines:
        parts = line.split()
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            continue
        pid, started = int(parts[0]), int(parts[1])
        if pid != os.getpid() and start_time(pid) == started:
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            except OSError:
                pass
    return killed
