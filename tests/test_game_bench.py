"""The bench game's figures: bootstrap intervals over games (spin_interval, ratio_interval)
and the turn times split by game and by character."""

import numpy as np

from planner.bench.game import ratio_interval, spin_interval


def test_games_that_all_answer_the_same_share_have_no_spread():
    assert spin_interval([(10, 5)] * 8) == (50.0, 50.0)


def test_the_interval_holds_the_pooled_share_and_narrows_with_more_games():
    # per-game (draws, played) of the kind the bench sees: 28 to 79 % answered
    games = [(49, 30), (38, 30), (66, 29), (73, 30), (48, 30), (25, 7), (66, 30), (58, 17),
             (55, 30), (56, 30), (40, 15), (42, 30), (53, 30), (86, 30)]
    pooled = 100.0 * sum(v for _, v in games) / sum(d for d, _ in games)
    lo, hi = spin_interval(games)
    assert lo < pooled < hi
    few_lo, few_hi = spin_interval(games[:4])
    assert few_hi - few_lo > hi - lo > 0.0
    # a game resampled keeps its own draws together: one long failing game cannot be split
    assert spin_interval([(100, 0), (10, 10)])[0] == 0.0
    assert np.isclose(spin_interval([(100, 0), (10, 10)])[1], 100.0)


def test_runs_whose_games_take_twice_as_long_have_a_ratio_of_two_whatever_the_resample():
    ours = [[200.0, 400.0, 600.0], [100.0, 300.0], [50.0]]
    theirs = [[t / 2.0 for t in g] for g in ours]
    assert ratio_interval(ours, theirs, 0.5) == (2.0, 2.0)
    assert ratio_interval(ours, theirs, 0.95) == (2.0, 2.0)
    assert all(np.isnan(ratio_interval([], theirs, 0.5)))


def test_the_ratio_interval_spans_the_ratios_of_the_resampled_games_enumerated():
    """Three paired games: every one of the 27 resamples enumerated here, the ratio of the
    pooled medians of each; the bootstrap's 90 % interval lies within their range and holds
    the middle of their distribution."""
    import itertools

    ours = [[300.0, 500.0], [800.0], [200.0, 250.0, 900.0]]
    theirs = [[250.0, 450.0], [300.0], [400.0, 100.0, 350.0]]
    ratios = []
    for pick in itertools.product(range(3), repeat=3):
        a = np.median([t for k in pick for t in ours[k]])
        b = np.median([t for k in pick for t in theirs[k]])
        ratios.append(a / b)
    lo, hi = ratio_interval(ours, theirs, 0.5)
    assert min(ratios) <= lo <= np.median(ratios) <= hi <= max(ratios)
    assert lo < hi


def test_the_played_games_turn_times_split_by_game_and_by_character_add_up_to_the_whole():
    from planner.bench.game import play_games

    r = play_games(max_games=1, max_turns=2)
    assert sorted(t for g in r["game_turn_ms"] for t in g) == r["turn_ms"]
    by = r["turn_ms_by_character"]
    assert sorted(t for ts in by.values() for t in ts) == r["turn_ms"]
    # the players alternate, Talos first
    assert {c: len(ts) for c, ts in by.items()} == {"talos": 1, "hyq": 1}
