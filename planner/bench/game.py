"""Bench section `game`: seeded Talos-vs-HyQ games, turn latency and how long games last.

Figures:
- turn.p50 / turn.p95 (ms): wall time of a whole turn (every draw of it: planning, 2PAC,
  motion, validation), measured around play_turn; turn.p50.talos (and so on) the same over
  one character's turns; turn.p50 / p95.vs_baseline with `ratio_ci90`, a bootstrap interval
  of the ratio over the paired games (ratio_interval);
- spins.valid (%): draws answered with a valid move, over all draws (respins included);
- game.turns_before_fall: median over games of the turns played before the first fall; a
  game still standing when its turn cap or the time budget stops it counts the turns it
  played (a lower bound, reported as `censored`);
- physics of every played move, recomputed frame by frame from the move records by the
  independent check of planner.bench.physics (whole-body COM of the recorded q, finite
  differences, its own force LP): game.frames_valid, game.swing_frames_valid,
  game.moves_fully_valid (%), game.max_foot_penetration (mm, any body into the mat),
  game.max_joint_speed_ratio, game.max_joint_accel (rad/s^2), game.max_com_accel (m/s^2),
  each also per character; game.transition_depth.p10 (mm inside the static region, 10th
  percentile of the transition points the played moves went through);
- game.win_rate.talos_vs_hyq (%): Talos's share of the wins among the games that ended;
  game.win_rate.anymal_vs_hyq, spins.valid.anymal_hyq and turn.p50 / p95.anymal_hyq the same
  over OTHER_PAIR_GAMES ANYmal-HyQ games.

Games run seeds 0 to MAX_GAMES - 1, up to MAX_TURNS turns each: a fixed set of games, so
that every figure but the timings replays exactly whatever the machine's load (a wall-clock
budget made the games played, and so the peak figures, depend on it). spins.valid carries a
90 % bootstrap interval over the games (`ci90`). About 15 minutes on an idle 2-core machine,
the ANYmal-HyQ games included (20 with a baseline revision: see BASELINE_VARIABLE).
"""

from __future__ import annotations

import math
import os
import statistics
import time

import numpy as np

from planner.bench import baseline, figure
from planner.bench.physics import check_move, summarise
from planner.game import engine as game

MAX_TURNS = 30
BUDGET_S = math.inf  # s: stop starting turns after this (callers wanting a quick look)
# A game is chaotic: a transition point moved by 3e-10 m (QP (13) solved another way) changed
# which draws seeds 0-5 played from turn 6 on, and their spins.valid from 56.3 to 45.8 %; one
# game's own share of spins answered ranged from 28 to 79 % over seeds 6-19. Twenty games (and
# the bootstrap interval over games beside the figure) make a difference of a few points
# readable, and end enough games for a win rate.
MAX_GAMES = 20
OTHER_PAIR_GAMES = 8  # ANYmal-HyQ games, for its win rate and spins
BOOTSTRAP_RESAMPLES = 2000
# A git revision (e.g. the commit an issue was filed against) whose Talos-HyQ games are
# played beside this run's: turn.p50 / p95.vs_baseline and spins.valid.baseline
BASELINE_VARIABLE = "TWISTER_BENCH_BASELINE"


def _percentile(sorted_values, p):
    if not sorted_values:
        return float("nan")
    k = (len(sorted_values) - 1) * p
    lo, hi = int(k), min(int(k) + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (k - lo)


def play_games(
    players=("talos", "hyq"),
    budget_s: float = BUDGET_S,
    max_games: int = MAX_GAMES,
    max_turns: int = MAX_TURNS,
    options: dict | None = None,
):
    t_start = time.perf_counter()
    draws, valid, lengths, censored = 0, 0, [], 0
    checks, depths, winners = {}, [], []  # type: ignore[var-annotated]
    per_game: list[tuple[int, int]] = []  # (draws, draws played) of each game
    game_turn_ms: list[list[float]] = []  # each game's turn times
    by_character: dict[str, list[float]] = {}  # turn times of each character's turns
    for seed in range(max_games):
        if time.perf_counter() - t_start > budget_s:
            break
        state = game.new_game(players, seed, options)
        played, fell = 0, False
        game_turn_ms.append([])
        while played < max_turns and time.perf_counter() - t_start <= budget_s:
            t0 = time.perf_counter()
            state, record = game.play_turn(state)
            ms = 1000.0 * (time.perf_counter() - t0)
            game_turn_ms[-1].append(ms)
            by_character.setdefault(record["character"], []).append(ms)
            draws += len(record["attempts"])
            valid += record["outcome"] != "fell"
            if record["outcome"] == "fell":
                fell = True
                winners.append(players[state["result"]["winner"]])
                break
            played += 1
            checks.setdefault(record["character"], []).append(check_move(record, record["character"]))
            depths += [t["depth"] for t in record["transitions"] if t.get("depth") is not None]
        lengths.append(played)
        censored += not fell
        per_game.append((draws - sum(d for d, _ in per_game), valid - sum(v for _, v in per_game)))
    return {
        "turn_ms": sorted(t for g in game_turn_ms for t in g),
        "draws": draws,
        "valid": valid,
        "lengths": lengths,
        "censored": censored,
        "seconds": time.perf_counter() - t_start,
        "checks": checks,
        "depths": sorted(depths),
        "winners": winners,
        "per_game": per_game,
        "game_turn_ms": game_turn_ms,
        "turn_ms_by_character": {c: sorted(t) for c, t in by_character.items()},
    }


def spin_interval(per_game, resamples: int = BOOTSTRAP_RESAMPLES) -> tuple[float, float]:
    """90 % bootstrap interval (%) of the share of draws played, the games resampled (a game's
    draws are not independent of one another: one stance may fail many)."""
    if not per_game:
        return float("nan"), float("nan")
    g = np.array(per_game, float)
    pick = _resampled_games(len(g), resamples)
    return _interval90(100.0 * g[pick, 1].sum(axis=1) / np.maximum(g[pick, 0].sum(axis=1), 1.0))


def _resampled_games(n: int, resamples: int) -> np.ndarray:
    """(resamples, n) game indices drawn with replacement, the same draws every run."""
    return np.random.default_rng(0).integers(0, n, (resamples, n))


def _interval90(values) -> tuple[float, float]:
    return float(np.percentile(values, 5)), float(np.percentile(values, 95))


def ratio_interval(ours, theirs, p: float, resamples: int = BOOTSTRAP_RESAMPLES) -> tuple[float, float]:
    """90 % bootstrap interval of the ratio of the p-th percentiles of two runs' turn times,
    `ours` and `theirs` each a list of games' turn times, the games resampled in pairs (game
    k of both runs starts from the same seed): how far the games played, not the machine's
    load, can move the ratio. (nan, nan) without paired games."""
    n = min(len(ours), len(theirs))
    if n == 0:
        return float("nan"), float("nan")
    ratios = []
    for row in _resampled_games(n, resamples):
        a = sorted(t for k in row for t in ours[k])
        b = sorted(t for k in row for t in theirs[k])
        if a and b:
            ratios.append(_percentile(a, p) / _percentile(b, p))
    if not ratios:
        return float("nan"), float("nan")
    return _interval90(ratios)


PHYSICS = (
    ("frames_valid", "%", ">= 99"),
    ("swing_frames_valid", "%", ">= 99"),
    ("moves_fully_valid", "%", ">= 95"),
    ("max_penetration_mm", "mm", "<= 2"),
    ("max_joint_speed_ratio", "", "<= 0.9"),
    ("max_joint_accel", "rad/s^2", "<= 40"),
    ("max_com_accel", "m/s^2", "<= 5"),
)
NAMES = {"max_penetration_mm": "max_foot_penetration"}


def physics_figures(r):
    groups = dict(r["checks"])
    groups["all"] = [c for cs in r["checks"].values() for c in cs]
    for who, checks in groups.items():
        s = summarise(checks)
        for key, unit, target in PHYSICS:
            name = "game." + NAMES.get(key, key) + ("" if who == "all" else f".{who}")
            yield figure(
                name,
                round(s[key], 3),
                unit,
                target=target,
                moves=s["moves"],
                frames=s["frames"],
                source="the bench games' played moves, independent check",
            )
    d = r["depths"]
    yield figure(
        "game.transition_depth.p10",
        round(1000.0 * _percentile(d, 0.1), 1),
        "mm",
        target="report",
        points=len(d),
    )


def run():
    revision = os.environ.get(BASELINE_VARIABLE)
    base: baseline.Baseline | dict | None = None
    if revision:
        try:
            base = baseline.start(revision, ("talos", "hyq"), MAX_GAMES, MAX_TURNS)
        except ValueError as exc:
            base = {"error": str(exc)}
    try:
        r = play_games()
    except BaseException:
        if isinstance(base, baseline.Baseline):
            baseline.stop(base)
        raise
    yield from _turn_figures(r["turn_ms"])
    # which character's turns the overall percentiles sit among (a turn is one player's)
    for character, times in sorted(r["turn_ms_by_character"].items()):
        yield from _turn_figures(times, f".{character}")
    yield _spins_figure("spins.valid", r["per_game"])
    if base is not None:
        b = base if isinstance(base, dict) else baseline.collect(base)
        yield from _baseline_figures(b, r, revision)
    yield figure(
        "game.turns_before_fall",
        statistics.median(r["lengths"]) if r["lengths"] else float("nan"),
        "turns",
        games=len(r["lengths"]),
        censored=r["censored"],
        lengths=r["lengths"],
        cap=MAX_TURNS,
    )
    yield _win_rate("talos", r["winners"])
    yield from physics_figures(r)
    # the other pairing, fewer games: its win rate (issue 10's fairness figure) and its spins
    a = play_games(("anymal", "hyq"), max_games=OTHER_PAIR_GAMES)
    yield _spins_figure("spins.valid.anymal_hyq", a["per_game"])
    yield from _turn_figures(a["turn_ms"], ".anymal_hyq")
    yield _win_rate("anymal", a["winners"])


def _turn_figures(turn_ms: list, suffix: str = ""):
    for name, p in (("turn.p50", 0.5), ("turn.p95", 0.95)):
        yield figure(name + suffix, round(_percentile(turn_ms, p), 1), "ms", turns=len(turn_ms))


def _spins_figure(name: str, per_game: list) -> dict:
    draws, valid = sum(d for d, _ in per_game), sum(v for _, v in per_game)
    return figure(
        name,
        round(100.0 * valid / draws, 1) if draws else float("nan"),
        "%",
        spins=draws,
        games=len(per_game),
        ci90=[round(v, 1) for v in spin_interval(per_game)],
    )


def _baseline_figures(b: dict, r: dict, revision: str):
    """The Talos-HyQ games' turn times and spins at the baseline revision, played beside
    this run's (planner.bench.baseline), and this run's over them."""
    if "error" in b:
        yield {"name": "turn.baseline", "error": b["error"]}
        return
    where = f"{revision} ({b['commit'][:10]}), the same games in the same run"
    for name, p in (("turn.p50", 0.5), ("turn.p95", 0.95)):
        ours, theirs = _percentile(r["turn_ms"], p), _percentile(b["turn_ms"], p)
        interval = ratio_interval(r["game_turn_ms"], b["game_turn_ms"], p)
        yield figure(
            f"{name}.vs_baseline",
            round(ours, 1),
            "ms",
            baseline=where,
            baseline_value=round(theirs, 1),
            target="ratio <= 1",
            ratio_ci90=[round(v, 2) for v in interval],
            turns=len(r["turn_ms"]),
            baseline_turns=len(b["turn_ms"]),
        )
    yield _spins_figure("spins.valid.baseline", b["per_game"]) | {"revision": where}


def _win_rate(character: str, winners: list):
    return figure(
        f"game.win_rate.{character}_vs_hyq",
        round(100.0 * winners.count(character) / len(winners), 1) if winners else float("nan"),
        "%",
        target="35-65",
        ended=len(winners),
        note=f"{character}'s share of the wins among the games that ended",
    )
