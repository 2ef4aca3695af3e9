"""A new time law for a motion's frames where its joints accelerate beyond a bound: the
path (every posture, in order) is kept and slowed down around the jolts, under eq (1).

The per-frame IK moves a joint at up to its speed cap as soon as a task or a collision row
asks for it, so a joint may go from rest to most of its URDF speed in one frame (measured on
the bench games: 1.3 % of the frames beyond 40 rad/s^2, peaks of 220). Smoothing such a jolt
in place makes the joint lag and then overtake its speed limit; slowing the motion down
there does not (a path-parameterisation as in TOPP: Pham, "A general, fast, and robust
implementation of the time-optimal path parameterization algorithm", 2014).

With s the frame index along the path and y_k = (dt * ds/dt)^2 on segment k (1 keeps the
frame rate), the velocity on segment k is d_k sqrt(y_k) / dt (d_k: the frames' difference)
and, at frame k, the acceleration of any quantity with differences d is, to second order
in the change of y,
    [ y_k (3 d_k - d_{k-1}) + y_{k-1} (d_k - 3 d_{k-1}) ] / (4 dt^2),
linear in y: joint accelerations, and the COM acceleration that decides eq (1) (the
zero-moment point in the support and the friction condition of planner.centroidal.balance, linear in
the COM acceleration at a frame's fixed COM), are linear constraints, and slowing down as
little as possible is an LP. Slowing down also moves the zero-moment point (the COM
decelerates), which is why balance is part of the LP and not checked afterwards only.
"""

from __future__ import annotations

import math

import numpy as np

from planner.centroidal.balance import Support
from planner.centroidal.settings import BALANCE_MARGIN as MARGIN, GRAVITY
from planner.solvers import solve_lp
from planner.wholebody.settings import (
    RETIME_KEEP_SHARE,
    RETIME_LP_ITERATIONS,
    RETIME_MAX_RATE_STEP,
    RETIME_MIN_RATE,
    RETIME_REACH,
    RETIME_SLACK_COST,
    ROUND_OFF,
    TINY,
)


def _coefficients(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(alpha, beta) of frames 1..n-2: acceleration * 4 dt^2 = alpha y_k + beta y_{k-1},
    from differences d (n-1, m) between consecutive frames."""
    return 3.0 * d[1:] - d[:-1], d[1:] - 3.0 * d[:-1]


def over_limit(D: np.ndarray, dt: float, limit: float) -> np.ndarray:
    """Frames 0..n-1 whose finite-difference acceleration of some column of D exceeds
    `limit` (end frames: False)."""
    acc = np.abs(np.diff(D, axis=0)) / dt**2
    out = np.zeros(len(D) + 1, bool)
    out[1:-1] = acc.max(axis=1) > limit
    return out


def peak_acceleration(D: np.ndarray, dt: float) -> float:
    """Largest finite-difference acceleration of any column of D (0 for two frames)."""
    return float(np.abs(np.diff(D, axis=0)).max() / dt**2) if len(D) > 1 else 0.0


def _windows(bad: np.ndarray, n_segments: int) -> list[tuple[int, int]]:
    """Ranges [a, b] of segments retimed around the frames in `bad` (merged when they
    overlap)."""
    out: list[list[int]] = []
    for k in np.flatnonzero(bad):
        a, b = max(0, int(k) - RETIME_REACH), min(n_segments - 1, int(k) + RETIME_REACH - 1)
        if out and a <= out[-1][1] + 1:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def segment_rates(
    D: np.ndarray, C: np.ndarray, dt: float, supports, limit: float, com_limits: tuple[float, float]
) -> np.ndarray | None:
    """y per segment (n-1,) of frames with joint differences D (n-1, m) and COM C (n, 3)
    at frame interval dt: 1 away from the frames whose joints accelerate beyond `limit`,
    less around them (the least slowing that brings them within it, or as close as balance
    allows), every frame keeping its zero-moment point MARGIN inside its `supports`
    (planner.centroidal.balance.Support or None), or no less inside than it was, and its COM
    acceleration within `com_limits` (horizontal per axis, vertical), or no larger than it
    was. None when no frame exceeds `limit` or no slower time law helps."""
    bad = over_limit(D, dt, limit)
    if not bad.any():
        return None
    y = np.ones(len(D))
    E = np.diff(C, axis=0)
    for a, b in _windows(bad, len(D)):
        window = _window_rates(D, E, C, dt, supports, limit, com_limits, a, b)
        if window is not None:
            y[a : b + 1] = window
    return None if np.all(y >= 1.0 - ROUND_OFF) else y


def _window_rates(D, E, C, dt, supports, limit, com_limits, a, b):
    """y of segments a..b (the others at 1), or None."""
    m = b - a + 1
    alpha, beta = _coefficients(D)
    calpha, cbeta = _coefficients(E)
    # frames k whose acceleration involves a segment of the window: k-1 or k in a..b
    frames = np.arange(max(1, a), min(len(D) - 1, b + 1) + 1)
    bound = 4.0 * limit * dt**2
    G, g0 = _window_rows(alpha, beta, frames, a, m)
    # only the joints that could exceed the bound at some rates of the box y <= 1
    keep = np.abs(alpha[frames - 1]) + np.abs(beta[frames - 1]) > bound * RETIME_KEEP_SHARE
    rows, rhs = _joint_rows(G[keep], g0[keep], bound)
    Gc, gc = _window_rows(calpha, cbeta, frames, a, m)
    balance, balance_rhs = [], []
    for i, k in enumerate(frames.tolist()):
        rows_k = _balance_rows((Gc[i], gc[i]), C[k], supports[k], dt, com_limits)
        balance.append(rows_k[0])
        balance_rhs.append(rows_k[1])
    if balance:
        rows.append(np.hstack([np.vstack(balance), np.zeros((sum(len(r) for r in balance_rhs), 1))]))
        rhs.append(np.concatenate(balance_rhs))
    steps = np.zeros((m - 1, m + 1))
    steps[np.arange(m - 1), np.arange(m - 1)] = -1.0
    steps[np.arange(m - 1), np.arange(1, m)] = 1.0
    rows += [steps, -steps]
    rhs += [np.full(m - 1, RETIME_MAX_RATE_STEP)] * 2
    G, u = np.vstack(rows), np.concatenate(rhs)
    cost = np.concatenate([-np.ones(m), [RETIME_SLACK_COST]])
    lb = np.concatenate([np.full(m, RETIME_MIN_RATE), [0.0]])
    ub = np.concatenate([np.ones(m), [1e3]])
    # exact LP: the proximal default leaves rows broken by a few rad/s^2 here
    # rows no rates of the box can break (most of the balance rows) only slow the solver
    reach = np.clip(G, 0.0, None) @ ub + np.clip(G, None, 0.0) @ lb
    G, u = G[reach > u - TINY], u[reach > u - TINY]
    res = solve_lp(cost, G, u, lb=lb, ub=ub, max_iter=RETIME_LP_ITERATIONS, regularisation=0.0)
    if not res.ok:
        return None
    return np.clip(np.asarray(res.x, float)[:m], RETIME_MIN_RATE, 1.0)


def _joint_rows(G: np.ndarray, g0: np.ndarray, bound: float) -> tuple[list, list]:
    """Rows +-(G y) - slack <= bound -+ g0 of joint accelerations G y + g0 (one row of G
    per joint and frame): the window's rates then the slack, as [rows], [rhs]."""
    slack = -np.ones((len(g0), 1))
    return [np.hstack([G, slack]), np.hstack([-G, slack])], [bound - g0, bound + g0]


def _window_rows(alpha: np.ndarray, beta: np.ndarray, frames: np.ndarray, a: int, m: int):
    """(G (F, c, m), g0 (F, c)): 4 dt^2 x the accelerations of `frames` = G y_window + g0,
    from the coefficients (alpha, beta of frames 1..n-2, see _coefficients) on segments k
    and k-1 of each frame k, a segment outside the window a..a+m-1 held at y = 1."""
    A, B = alpha[frames - 1], beta[frames - 1]
    G = np.zeros((len(frames), A.shape[1], m))
    g0 = np.zeros(A.shape)
    for seg, coef in ((frames - a, A), (frames - 1 - a, B)):
        inside = (seg >= 0) & (seg < m)
        G[np.flatnonzero(inside), :, seg[inside]] = coef[inside]
        g0 += np.where(inside[:, None], 0.0, coef)
    return G, g0


def _balance_rows(com, c: np.ndarray, support: Support | None, dt: float, com_limits):
    """Rows (G, u) keeping one frame in balance (see segment_rates) for its COM
    acceleration acc = (G_c y + g_c) / (4 dt^2): its COM acceleration's bounds alone for a
    frame without support area."""
    Gc, gc = com
    Gc, gc = Gc / (4.0 * dt**2), gc / (4.0 * dt**2)
    acc0 = Gc.sum(axis=1) + gc  # the acceleration at today's time law
    # |acc| within the limits per axis (horizontal, horizontal, vertical), or no larger
    # than today's: rows +axis, -axis in turn
    top = np.maximum([com_limits[0], com_limits[0], com_limits[1]], np.abs(acc0))
    rows = np.stack([Gc, -Gc], axis=1).reshape(6, -1)
    rhs = np.stack([top - gc, top + gc], axis=1).reshape(6)
    if support is None:
        return rows, rhs
    s = support
    h = float(c[2] - s.z0)
    lift0 = GRAVITY + acc0[2]
    zmp0 = c[:2] - h * acc0[:2] / lift0 if lift0 > 0 else c[:2]
    margin = np.minimum(MARGIN, s.b - s.A @ zmp0)  # no less inside than it was
    # A (c_xy (g + a_z) - h a_xy) <= (b - margin) (g + a_z), a row per edge of the support
    A0, A1 = s.A[:, :1], s.A[:, 1:2]
    w = s.A @ c[:2] - (s.b - margin)
    edges = w[:, None] * Gc[2] - h * (A0 * Gc[0] + A1 * Gc[1])
    edges_rhs = -w * (GRAVITY + gc[2]) + h * (A0[:, 0] * gc[0] + A1[:, 0] * gc[1])
    # sx a_x + sy a_y - mu a_z <= mu g, no tighter than today's
    sx, sy = _SIGNS[:, :1], _SIGNS[:, 1:]
    slack0 = s.mu * lift0 - sx[:, 0] * acc0[0] - sy[:, 0] * acc0[1]
    friction = sx * Gc[0] + sy * Gc[1] - s.mu * Gc[2]
    friction_rhs = s.mu * (GRAVITY + gc[2]) - sx[:, 0] * gc[0] - sy[:, 0] * gc[1] + np.maximum(0.0, -slack0)
    return np.vstack([rows, edges, friction]), np.concatenate([rhs, edges_rhs, friction_rhs])


# the four sign pairs (sx, sy) of the friction pyramid's faces
_SIGNS = np.array([(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)])


def whole_frames(y: np.ndarray) -> np.ndarray:
    """y slowed a little further around each run of slowed segments, so that each run adds
    a whole number of frames' time: the frames before, between and after the runs then
    fall on frames of the old time law, where they are those frames unchanged (resampled
    and checked again they would only cost time). The extra slowing, under a frame's time
    per run, is spread over enough segments around the run that the rates step by no more
    than RETIME_MAX_RATE_STEP where it starts and ends, as the LP's own rates."""
    y = np.asarray(y, float).copy()
    # a run's rates scaled by c keep their steps within the bound; its ends step by 1 - c
    most = 1.0 / np.sqrt(1.0 - RETIME_MAX_RATE_STEP) - 1.0
    slow = np.flatnonzero(y < 1.0 - ROUND_OFF)
    runs = [[int(r[0]), int(r[-1])] for r in np.split(slow, np.flatnonzero(np.diff(slow) > 1) + 1) if r.size]
    ranges: list[list[int]] = []
    for a, b in runs:
        if ranges and a <= ranges[-1][1] + 1:
            a = ranges.pop()[0]  # the ranges met: one run
        a, b = _spread(y, a, b, most)
        while ranges and a <= ranges[-1][1] + 1:
            a, b = _spread(y, ranges.pop()[0], b, most)
        ranges.append([a, b])
    for a, b in ranges:
        inverse = 1.0 / np.sqrt(y[a : b + 1])
        extra = float(inverse.sum()) - (b - a + 1)  # frames' time the range adds
        short = math.ceil(extra - ROUND_OFF) - extra
        if short > 0.0:
            y[a : b + 1] /= (1.0 + short / float(inverse.sum())) ** 2
    return y


def _spread(y: np.ndarray, a: int, b: int, most: float) -> tuple[int, int]:
    """Segments a..b widened (within the motion) by a segment of the old rate on either side
    (where the scaled rates meet it, they step by 1 - c at most), then until their time, in
    frames, is enough to take up to a frame more at a relative slowing of `most`."""
    a, b = max(0, a - 1), min(len(y) - 1, b + 1)
    while float((1.0 / np.sqrt(y[a : b + 1])).sum()) * most < 1.0 and (a > 0 or b < len(y) - 1):
        a, b = max(0, a - 1), min(len(y) - 1, b + 1)
    return a, b


def frame_times(y: np.ndarray, dt: float) -> np.ndarray:
    """Times of the frames (n,) under segment rates y (n-1,)."""
    return np.concatenate([[0.0], np.cumsum(dt / np.sqrt(y))])
