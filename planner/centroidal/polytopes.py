"""H-polytopes {x : A x <= b} in 3D and 2D, as plain data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.centroidal.settings import CONTAINS_TOL


@dataclass(frozen=True, eq=False)
class Polytope:
    """{x : A x <= b}; `vertices` (optional, for display) are the V-representation."""

    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray | None = None

    def contains(self, x, tol: float = CONTAINS_TOL) -> bool:
        return bool(np.all(self.A @ np.asarray(x, float) <= self.b + tol))

    def violation(self, x) -> float:
        """Largest constraint violation at x (<= 0 inside)."""
        if self.A.shape[0] == 0:
            return -np.inf
        return float(np.max(self.A @ np.asarray(x, float) - self.b))

    def transformed(self, rotation, translation) -> Polytope:
        """The polytope moved by x_world = R x_local + t."""
        R = np.asarray(rotation, float)
        t = np.asarray(translation, float)
        A = self.A @ R.T
        b = self.b + A @ t
        verts = None if self.vertices is None else self.vertices @ R.T + t
        return Polytope(A, b, verts)

    def intersect(self, other: Polytope) -> Polytope:
        return Polytope(np.vstack([self.A, other.A]), np.concatenate([self.b, other.b]), None)


def box(lo, hi) -> Polytope:
    """The axis-aligned box {lo <= x <= hi}."""
    return Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -np.asarray(lo, float)]))


def intersection(polytopes) -> Polytope:
    polytopes = list(polytopes)
    if not polytopes:
        return Polytope(np.zeros((0, 3)), np.zeros(0), None)
    return Polytope(np.vstack([p.A for p in polytopes]), np.concatenate([p.b for p in polytopes]), None)
