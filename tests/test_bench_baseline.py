"""The bench's same-run baseline: another revision's games played in a worktree beside ours."""

import subprocess
from pathlib import Path

import pytest

from planner.bench import baseline, game as game_bench
from planner.game import engine as game

ROOT = baseline.repository_root()
pytestmark = pytest.mark.skipif(ROOT is None, reason="needs a git checkout")


def _clean(paths) -> bool:
    return subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD", "--", *paths]).returncode == 0


def _worktrees() -> str:
    return subprocess.run(["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True).stdout


def test_the_checked_out_revision_as_baseline_plays_the_same_games_and_leaves_no_worktree():
    if not _clean(["planner/game", "planner/wholebody", "planner/centroidal", "characters"]):
        pytest.skip("uncommitted planner changes: HEAD is not the code under test")
    b = baseline.start("HEAD", ("talos", "hyq"), games=1, turns=2)
    assert str(b.worktree) in _worktrees()
    out = baseline.collect(b)
    assert "error" not in out, out
    state, draws, valid = game.new_game(("talos", "hyq"), 0, None), 0, 0
    for _ in range(2):
        state, record = game.play_turn(state)
        draws += len(record["attempts"])
        valid += record["outcome"] != "fell"
    assert [tuple(g) for g in out["per_game"]] == [(draws, valid)]
    assert len(out["turn_ms"]) == 2 and all(t > 0.0 for t in out["turn_ms"])
    assert [sorted(g) for g in out["game_turn_ms"]] == [out["turn_ms"]]   # per game, for the ratio's interval
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    assert out["commit"] == head.stdout.strip()
    assert not Path(b.worktree).exists() and str(b.worktree) not in _worktrees()


def test_an_unknown_revision_is_refused_naming_it():
    with pytest.raises(ValueError, match="no-such-revision"):
        baseline.start("no-such-revision", ("talos", "hyq"), games=1, turns=1)


def test_a_section_that_fails_stops_its_baseline_and_removes_the_worktree(monkeypatch):
    started = []

    def start(*args):
        b = real_start(*args)
        started.append(b)
        return b

    def fail(*args, **kwargs):
        raise RuntimeError("our games failed")

    real_start = baseline.start
    monkeypatch.setattr(baseline, "start", start)
    monkeypatch.setattr(game_bench, "play_games", fail)
    monkeypatch.setenv(game_bench.BASELINE_VARIABLE, "HEAD")
    with pytest.raises(RuntimeError, match="our games failed"):
        list(game_bench.run())
    (b,) = started
    assert b.process.poll() is not None   # the child plays no more
    assert not Path(b.worktree).exists() and str(b.worktree) not in _worktrees()
