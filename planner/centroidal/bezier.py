"""Timed Bezier curves in 3D (paper section 6.1): evaluation, derivatives, splitting,
and the one / two attractor curves of equations (8) and (9).

A curve is defined on [0, T]; internally u = t / T in [0, 1]. Derivatives are with
respect to real time, hence the 1/T factors.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np


@dataclass(frozen=True, eq=False)
class State:
    """COM position, velocity and acceleration (the paper's x = (c, c', c''))."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @staticmethod
    def at_rest(position) -> State:
        p = np.asarray(position, float).reshape(3)
        return State(p, np.zeros(3), np.zeros(3))


_MAX_TABLE = 16
# Read-only binomial rows for the degrees used here (<= 16); larger degrees compute them.
_BINOM = tuple(np.array([comb(n, k) for k in range(n + 1)], float) for n in range(_MAX_TABLE + 1))
_RANGE = tuple(np.arange(n + 1) for n in range(_MAX_TABLE + 1))
for _row in _BINOM + _RANGE:
    _row.setflags(write=False)


def bernstein(n: int, u) -> np.ndarray:
    """Bernstein basis of degree n at parameters u: shape (len(u), n + 1)."""
    u = np.atleast_1d(np.asarray(u, float))[:, None]
    if n <= _MAX_TABLE:
        binom, k = _BINOM[n], _RANGE[n]
    else:
        k = np.arange(n + 1)
        binom = np.array([comb(n, i) for i in k], float)
    return binom * u**k * (1.0 - u) ** (n - k)


@dataclass(frozen=True, eq=False)
class Bezier:
    """c(t) = sum_k B_k^n(t / T) P_k for t in [0, T]."""

    points: np.ndarray  # (n + 1, 3)
    duration: float = 1.0

    def __post_init__(self):
        if self.duration <= 0.0:
            raise ValueError(f"a Bezier curve needs a positive duration, got {self.duration}")

    @property
    def degree(self) -> int:
        return self.points.shape[0] - 1

    def __call__(self, t) -> np.ndarray:
        """Positions at times t (scalar -> (3,), array -> (m, 3))."""
        scalar = np.ndim(t) == 0
        u = np.clip(np.atleast_1d(np.asarray(t, float)) / self.duration, 0.0, 1.0)
        out = bernstein(self.degree, u) @ self.points
        return out[0] if scalar else out

    def derivative(self, order: int = 1) -> Bezier:
        """The derivative curve (with respect to time), same duration."""
        P = self.points
        for _ in range(order):
            n = P.shape[0] - 1
            if n == 0:
                P = np.zeros((1, P.shape[1]))
                continue
            P = n * np.diff(P, axis=0) / self.duration
        return Bezier(P, self.duration)

    def velocity(self, t) -> np.ndarray:
        return self.derivative(1)(t)

    def acceleration(self, t) -> np.ndarray:
        return self.derivative(2)(t)

    def state(self, t: float) -> State:
        return State(self(t), self.velocity(t), self.acceleration(t))

    def split(self, u: float) -> tuple[Bezier, Bezier]:
        """De Casteljau split at normalised u in (0, 1): curves on [0, uT] and [uT, T].

        Both halves keep the real-time parametrisation of the original, so their
        durations are u T and (1 - u) T.
        """
        if not 0.0 < u < 1.0:
            raise ValueError(f"split parameter must be in (0, 1), got {u}")
        left, right = split_points(self.points, u)
        return Bezier(left, u * self.duration), Bezier(right, (1.0 - u) * self.duration)


def split_points(points: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
    """Control points of the two halves of a Bezier curve split at u (de Casteljau)."""
    n = points.shape[0] - 1
    left = np.empty_like(points)
    right = np.empty_like(points)
    level = points.copy()
    for k in range(n + 1):
        left[k] = level[0]
        right[n - k] = level[-1]
        level = (1.0 - u) * level[:-1] + u * level[1:]
    return left, right


def prefix_points(points: np.ndarray, u) -> np.ndarray:
    """Control points of the sub-curves [0, u] for many u at once: shape (len(u), n+1, 3).

    The k-th control point of the left half is the first point of de Casteljau level k.
    """
    n = points.shape[0] - 1
    u = np.atleast_1d(np.asarray(u, float))[:, None, None]
    out = np.empty((u.shape[0], n + 1, points.shape[1]))
    # de Casteljau run for all u at once: the first point of level k is left point k
    level = np.broadcast_to(points, out.shape)
    for k in range(n + 1):
        out[:, k] = level[:, 0]
        level = (1.0 - u) * level[:, :-1] + u * level[:, 1:]
    return out


def suffix_points(points: np.ndarray, u) -> np.ndarray:
    """Control points of the sub-curves [u, 1] for many u at once: shape (len(u), n+1, 3)."""
    return prefix_points(points[::-1], 1.0 - np.atleast_1d(np.asarray(u, float)))[:, ::-1]


def boundary_points(degree: int, duration: float, start: State, end: State) -> tuple[np.ndarray, np.ndarray]:
    """(P0, P1, P2) and (P_{n-2}, P_{n-1}, P_n) fixing position, velocity and acceleration
    at both ends of a curve of the given degree and duration (section 6.1).

    The paper writes them for T = 1; with u = t / T, c'(t) = B'(u) / T, hence the T and
    T^2 factors on the velocities and accelerations.
    """
    n, T = degree, duration
    if n < 5:
        raise ValueError(
            "boundary conditions on position, velocity and acceleration at both ends need a degree >= 5"
        )
    p0, v0, a0 = (np.asarray(x, float) for x in (start.position, start.velocity, start.acceleration))
    p1, v1, a1 = (np.asarray(x, float) for x in (end.position, end.velocity, end.acceleration))
    P1 = p0 + T * v0 / n
    P2 = T * T * a0 / (n * (n - 1)) + 2.0 * P1 - p0
    Q1 = p1 - T * v1 / n
    Q2 = T * T * a1 / (n * (n - 1)) + 2.0 * Q1 - p1
    return np.stack([p0, P1, P2]), np.stack([Q2, Q1, p1])


def attractor_curve(start: State, end: State, attractors, duration: float) -> Bezier:
    """Curve of degree 5 + len(attractors): boundary points at both ends, the attractors
    in between. One attractor gives equation (8) (degree 6), two give equation (9)
    (degree 7), none the rest-to-rest quintic.
    """
    attractors = np.asarray(attractors, float).reshape(-1, 3)
    n = 5 + attractors.shape[0]
    head, tail = boundary_points(n, duration, start, end)
    return Bezier(np.vstack([head, attractors, tail]), duration)


def one_attractor_curve(start: State, end: State, attractor, duration: float) -> Bezier:
    """Equation (8): degree 6, the transition point as the middle control point P3."""
    return attractor_curve(start, end, np.reshape(attractor, (1, 3)), duration)


def two_attractor_curve(start: State, end: State, first, second, duration: float) -> Bezier:
    """Equation (9): degree 7, the two transition points as P3 and P4."""
    return attractor_curve(start, end, np.vstack([first, second]), duration)


def segment(a, b, duration: float) -> Bezier:
    """Straight segment a -> b at rest at both ends: the quintic smoothstep time law
    10u^3 - 15u^4 + 6u^5 is exactly the Bezier with control points (a, a, a, b, b, b)."""
    return attractor_curve(State.at_rest(a), State.at_rest(b), np.zeros((0, 3)), duration)
