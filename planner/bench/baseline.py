"""The bench's seeded games played by another revision of this repository, in the same run.

A turn's wall time depends on the machine and on what else runs on it, so "no slower than
before" is only readable against the earlier code timed beside the current one. `start`
checks the revision out in a temporary git worktree and plays the games there in a child
process (this interpreter, the revision's own `planner` first on its path) while the caller
plays its own; `collect` waits for it and removes the worktree. Both sides then share the
machine's load. The child knows both layouts of the game engine (`planner.game.engine`, and
the single module `planner.game` of the first revisions).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import typing
from dataclasses import dataclass
from pathlib import Path

# The child: the same loop as planner.bench.game.play_games (seeds 0.., up to `turns` turns,
# a fall ends the game), timing play_turn alone, on the revision's own engine.
_CHILD = r"""
import json, sys, time
try:
    from planner.game import engine as game
except ImportError:
    from planner import game
job = json.load(sys.stdin)
per_game, game_turn_ms = [], []
for seed in range(job["games"]):
    state = game.new_game(tuple(job["players"]), seed, None)
    draws = valid = 0
    game_turn_ms.append([])
    for _ in range(job["turns"]):
        t0 = time.perf_counter()
        state, record = game.play_turn(state)
        game_turn_ms[-1].append(1000.0 * (time.perf_counter() - t0))
        draws += len(record["attempts"])
        valid += record["outcome"] != "fell"
        if record["outcome"] == "fell":
            break
    per_game.append((draws, valid))
turn_ms = sorted(t for g in game_turn_ms for t in g)
print(json.dumps({"turn_ms": turn_ms, "per_game": per_game, "game_turn_ms": game_turn_ms}))
"""


@dataclass
class Baseline:
    revision: str
    commit: str
    root: Path  # the repository the worktree belongs to
    worktree: Path
    process: subprocess.Popen
    log: typing.IO[str]


def repository_root() -> Path | None:
    """The git checkout this package runs from, or None (an installed copy)."""
    try:
        return Path(_git(Path(__file__).resolve().parents[2], "rev-parse", "--show-toplevel").strip())
    except (OSError, subprocess.CalledProcessError):
        return None


def start(revision: str, players, games: int, turns: int) -> Baseline:
    """Check `revision` out and start its games; ValueError naming what is missing."""
    root = repository_root()
    if root is None:
        raise ValueError("baseline: the bench runs from an installed copy, not a git checkout")
    try:
        commit = _git(root, "rev-parse", "--verify", f"{revision}^{{commit}}").strip()
    except subprocess.CalledProcessError:
        raise ValueError(f"baseline: {revision!r} is not a revision of {root}") from None
    worktree = Path(tempfile.mkdtemp(prefix="twister-baseline-"))
    try:
        _git(root, "worktree", "add", "--detach", "--force", str(worktree), commit)
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(worktree, ignore_errors=True)
        raise ValueError(f"baseline: cannot check {revision!r} out: {exc.stderr.strip()}") from None
    env = dict(os.environ, PYTHONPATH=str(worktree))
    # stderr to a file: a child's warnings must not fill a pipe nobody reads until the end
    log = tempfile.TemporaryFile(mode="w+")
    process = subprocess.Popen(
        [sys.executable, "-c", _CHILD],
        cwd=worktree,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
    )
    assert process.stdin is not None
    process.stdin.write(json.dumps({"players": list(players), "games": games, "turns": turns}))
    process.stdin.close()
    return Baseline(revision, commit, root, worktree, process, log)


def collect(b: Baseline) -> dict:
    """{"turn_ms", "per_game", "game_turn_ms" (each game's turn times), "commit"} of the
    baseline's games, or {"error": why}; the worktree is removed either way."""
    try:
        assert b.process.stdout is not None
        out = b.process.stdout.read()
        b.process.wait()
        if b.process.returncode != 0:
            b.log.seek(0)
            tail = b.log.read().strip().splitlines()[-1:] or ["(no output)"]
            return {"error": f"baseline {b.revision} failed: {tail[0]}"}
        return {**json.loads(out), "commit": b.commit}
    finally:
        _remove(b)


def stop(b: Baseline) -> None:
    """End the baseline's games unfinished (the caller's own failed) and remove the worktree:
    the child would otherwise play on for the section's whole length."""
    b.process.kill()
    b.process.wait()
    _remove(b)


def _remove(b: Baseline) -> None:
    b.log.close()
    shutil.rmtree(b.worktree, ignore_errors=True)
    # forget the worktree whose folder is gone
    subprocess.run(["git", "-C", str(b.root), "worktree", "prune"], capture_output=True)


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout
