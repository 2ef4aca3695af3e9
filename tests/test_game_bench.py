"""The bench game's spin interval: a bootstrap over games (planner.bench.game.spin_interval)."""

import numpy as np

from planner.bench.game import spin_interval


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
