"""The `service.stream.fanout` figure's computation (server/bench/fanout.py), against synthetic
arrival times of known rate and lateness: the least-squares rate and its error checked by an
independent fit and by the spread of many simulated streams; the judgement passing streams at
the motion's rate with the lateness measured on the bench's cluster (stalls, correlated
frames) and failing a slower stream, a drifting one, one that drops a frame, an unpaced one,
and a measurement too noisy to tell."""
from __future__ import annotations

import math

import numpy as np
import pytest

from server.bench.fanout import RESOLUTION, Delivery, Z, drift_ms, judge, rate_fit

RATE, N = 50.0, 195  # the bench's motion: 195 frames at 50 fps


def lateness(rng, shape, sd=0.010, rho=0.7):
    """One-sided AR(1) lateness (s), as measured: 0-30 ms, each frame's correlated with the
    next few (lag-1 correlation 0.5-0.8 on the bench's cluster)."""
    x = np.zeros(shape[:-1])
    out = np.empty(shape)
    for k in range(shape[-1]):
        x = rho * x + rng.normal(0.0, sd * math.sqrt(1 - rho**2), shape[:-1])
        out[..., k] = x
    return np.abs(out)


def schedule(rate=RATE, n=N, t0=1000.0):
    return t0 + np.arange(n) / rate


def watchers(rng, m=50, **kw):
    return [Delivery.of(list(schedule() + e), RATE) for e in lateness(rng, (m, N), **kw)]


def test_rate_is_the_least_squares_fit_and_lag_0_its_textbook_error():
    rng = np.random.default_rng(0)
    t = schedule(49.0) + rng.normal(0, 0.004, N)
    k = np.arange(N)
    slope, icpt = np.polyfit(k, t, 1)
    resid = t - (icpt + slope * k)
    se_slope = math.sqrt(resid @ resid / (N - 2) / ((k - k.mean()) @ (k - k.mean())))
    rate, se = rate_fit(t, lag=0)
    assert rate == pytest.approx(1 / slope, rel=1e-9)
    assert se == pytest.approx(se_slope / slope**2, rel=1e-6)
    assert rate_fit(schedule())[0] == pytest.approx(RATE, rel=1e-9)
    assert rate_fit(schedule())[1] == pytest.approx(0.0, abs=1e-6)
    assert all(math.isnan(x) for x in rate_fit([1.0, 1.02]))
    assert all(math.isnan(x) for x in rate_fit([1.0] * 10))


def test_error_matches_the_spread_of_rates_when_lateness_is_correlated():
    """2,000 streams at exactly 50 fps: the rates' mean is 50 and their spread is what
    rate_fit's error says (within 25 %); the textbook error, blind to the correlation, is
    well under it."""
    rng = np.random.default_rng(1)
    streams = schedule() + lateness(rng, (2000, N))
    fits = np.array([rate_fit(t) for t in streams])
    textbook = np.array([rate_fit(t, lag=0)[1] for t in streams])
    spread = fits[:, 0].std()
    assert fits[:, 0].mean() == pytest.approx(RATE, abs=0.005)
    assert np.median(fits[:, 1]) == pytest.approx(spread, rel=0.25)
    assert np.median(textbook) < 0.75 * spread
    assert np.mean(np.abs(fits[:, 0] - RATE) / fits[:, 1] > Z) < 1e-3


def test_a_stream_at_the_motion_rate_passes_though_its_lowest_estimate_is_below_it():
    rng = np.random.default_rng(2)
    groups = [watchers(rng) for _ in range(20)]
    verdicts = [judge(ds, N, RATE) for ds in groups]
    assert sum(not v["full_rate"] for v in verdicts) <= 1
    # what `min >= 50` would have judged: the lowest of 50 estimates of exactly 50
    assert sum(min(d.rate for d in ds) < RATE for ds in groups) >= 18
    assert all(v["frames_missing_max"] == 0 for v in verdicts)


def test_a_stall_caught_up_passes():
    """A 130 ms stall mid-move, then the frames due meanwhile at once: the pacing against an
    absolute clock (server/stream.py) keeps the schedule, so the rate is the motion's."""
    rng = np.random.default_rng(3)
    t = schedule() + lateness(rng, (N,), sd=0.003)
    due = t[90:97]
    t[90:97] = np.maximum(due, t[90] + 0.130)
    v = judge([Delivery.of(list(t), RATE)], N, RATE)
    assert v["full_rate"], v


def test_a_few_ms_more_lateness_at_the_start_passes_though_many_errors_off():
    """On a quiet machine the error is tiny (0.004 fps measured) and a few ms of lateness
    while the move's reply and state go out puts the fit many errors off 50, yet the fitted
    schedule ends the move a fraction of a frame off: within the frame the judgement allows.
    Not when it adds up to a frame and a half (30 ms later by the end)."""
    rng = np.random.default_rng(6)
    t = schedule() + lateness(rng, (N,), sd=0.0005)
    t[:60] += 0.005  # the first 1.2 s 5 ms later
    v = judge([Delivery.of(list(t), RATE)], N, RATE)
    assert v["z_highest"] > Z and v["full_rate"], v
    late = schedule() + np.linspace(0, 0.030, N) + lateness(rng, (N,), sd=0.0005)
    v = judge([Delivery.of(list(late), RATE)], N, RATE)
    assert not v["full_rate"] and "a frame over the move" in v["why_not"]


@pytest.mark.parametrize(
    "make, why",
    [
        # delivers 45 fps: the same 195 frames over 4.3 s
        (lambda rng: schedule(45.0) + lateness(rng, (N,)), "rates"),
        # drifts: lateness grows by 40 ms over the move (49.5 fps)
        (lambda rng: schedule() + np.linspace(0, 0.040, N) + lateness(rng, (N,), sd=0.005), "rates"),
        # not paced: every frame within 20 ms
        (lambda rng: schedule(10_000.0) + lateness(rng, (N,), sd=0.001), "rates"),
        # drops frame 97 (a slow reader's, server/stream.py), the others on time
        (lambda rng: np.delete(schedule() + lateness(rng, (N,)), 97), "missing"),
        # a machine so loaded that the arrivals cannot tell 2.5 % off the rate
        (lambda rng: schedule() + lateness(rng, (N,), sd=0.300), "too large"),
    ],
)
def test_a_stream_short_of_the_motion_rate_fails(make, why):
    """One such watcher among 49 that pass (a seed whose 49 pass: a set at the rate may fail
    now and then; the two tests above bound how often)."""
    rng = np.random.default_rng(5)
    good = watchers(rng, m=49)
    bad = Delivery.of(list(make(rng)), RATE)
    v = judge([*good, bad], N, RATE)
    assert not v["full_rate"]
    assert why in v["why_not"]
    assert judge(good, N, RATE)["full_rate"]


def test_the_resolution_a_passing_judgement_guarantees():
    """A passing rate is within Z errors (or one frame over the move) of the motion's, and Z
    errors within RESOLUTION of it: a rate more than 2.5 % off cannot pass, however noisy the
    arrivals, and one a frame off passes only when the arrivals cannot tell."""
    limit = RESOLUTION * RATE / Z  # the largest error judged

    def verdict(rate, se):
        return judge([Delivery(N, rate, se, 0.0, 0.0)], N, RATE)

    assert verdict(RATE * (1 - RESOLUTION) - 0.01, limit)["why_not"].count("rates") == 1
    assert "too large" in verdict(RATE, 1.01 * limit)["why_not"]
    assert not verdict(49.4, 0.1)["full_rate"]
    assert verdict(49.9, 0.05)["full_rate"]
    one_frame = RATE / (N - 1)
    assert verdict(RATE - 0.9 * one_frame, 0.001)["full_rate"]
    assert not verdict(RATE - 1.1 * one_frame, 0.001)["full_rate"]
    assert not verdict(float("nan"), float("nan"))["full_rate"]
    assert not judge([], N, RATE)["full_rate"]


def test_drift_is_the_lateness_growth_between_the_first_and_last_tenths():
    t = schedule() + np.linspace(0, 0.040, N)
    # medians of frames 1-19 and 176-194: lateness at frames 10 and 185
    assert drift_ms(list(t), RATE) == pytest.approx(40.0 * (185 - 10) / (N - 1), abs=0.01)
    assert drift_ms(list(schedule()), RATE) == pytest.approx(0.0, abs=1e-6)
