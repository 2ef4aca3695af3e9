"""The whole-body COM of a tracked motion moved back over its support, where the finite
differences of its frames break eq (1), and smoothed where they accelerate it faster than
ACCELERATION.

On the flat mat every contact point lies in the plane z = z0 and has the same linearised
friction cone (4 rays about z: |f_x| + |f_y| <= mu f_z). With zero angular momentum rate
(as 2PAC plans), eq (1) then holds exactly when
  (a) the zero-moment point  p = c_xy - (c_z - z0) c''_xy / (g + c''_z)  lies in the
      convex hull of the frame's contact points (forces w_i F at the points, with weights
      w_i the convex coordinates of p, give the wrench: their moment about p vanishes),
  (b) |c''_x| + |c''_y| <= mu (g + c''_z)  (the total force is in the common cone).
Holding each frame's height c_z and vertical acceleration c''_z, both conditions are linear
in the horizontal COM of the frames (c'' by second differences): moving the COM back
inside is a small QP over a window of frames around those that break them, the frames
just outside the window fixed so that the motion stays continuous. The heights are
smoothed first, by a QP of their own on the vertical accelerations.

Why it is needed: the per-frame IK tracks the 2PAC curve (valid by construction) within
a centimetre, and a millimetre of tracking error changing over a tenth of a second is a
COM acceleration of a few tenths of m/s^2. On one Talos sole (13 cm wide) that moves the
zero-moment point by centimetres (h / g = 9 cm per m/s^2): measured on the bench games,
the frames out of balance of Talos's played moves had COM accelerations of 0.4-5 m/s^2,
all with a limb in the air.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.centroidal.settings import (
    ACCELERATION,
    ACCELERATION_TOL,
    BALANCE_MARGIN,
    BALANCE_REACH,
    GRAVITY,
    HORIZONTAL,
    SMOOTHNESS,
    SUPPORT_COLLINEAR_TOL,
    SUPPORT_DIGITS,
    SUPPORT_EDGE_TOL,
    VERTICAL,
)
from planner.solvers import solve_qp


@dataclass(frozen=True)
class Support:
    """A frame's support: A p <= b (unit rows) is the hull of its contact points in the
    plane z = z0; mu the friction of its cone (the smallest of its contacts')."""

    A: np.ndarray
    b: np.ndarray
    z0: float
    mu: float


def support_of(points: np.ndarray, mu: float) -> Support | None:
    """Support of contact points (k, 3) on one horizontal plane; None when their hull has
    no area (a single point or a segment: no margin to keep)."""
    P = np.asarray(points, float)
    hull = _hull(P[:, :2])
    if len(hull) < 3:
        return None
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.column_stack([edges[:, 1], -edges[:, 0]])  # outward for a CCW hull
    norms = np.linalg.norm(normals, axis=1)
    keep = norms > SUPPORT_EDGE_TOL
    A = normals[keep] / norms[keep, None]
    b = np.einsum("ij,ij->i", A, hull[keep])
    return Support(A, b, float(P[:, 2].mean()), float(mu))


def _hull(P: np.ndarray) -> np.ndarray:
    """Convex hull of 2D points, counter-clockwise, without collinear points (monotone
    chain)."""
    pts = sorted({(round(float(x), SUPPORT_DIGITS), round(float(y), SUPPORT_DIGITS)) for x, y in P})
    if len(pts) < 3:
        return np.array(pts, float).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []  # type: ignore[var-annotated]
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= SUPPORT_COLLINEAR_TOL:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= SUPPORT_COLLINEAR_TOL:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], float)


def _second_differences(X: np.ndarray, dt: float) -> np.ndarray:
    out = np.zeros_like(X)
    out[1:-1] = (X[2:] - 2.0 * X[1:-1] + X[:-2]) / dt**2
    return out


def _accelerations(C: np.ndarray, dt: float) -> np.ndarray:
    """Second differences, the end frames taking their neighbours'."""
    acc = _second_differences(C, dt)
    if len(C) > 2:
        acc[0], acc[-1] = acc[1], acc[-2]
    return acc


def balance_margins(com: np.ndarray, dt: float, supports) -> np.ndarray:
    """Per frame, how far (m) the zero-moment point is inside the support, or the friction
    condition's slack in the same units when that is smaller (< 0: eq (1) broken; -inf
    for a COM falling faster than g); +inf where the support is None. The end frames take
    their neighbours' accelerations."""
    C = np.asarray(com, float)
    acc = _accelerations(C, dt)
    out = np.full(len(C), np.inf)
    for k, s in enumerate(supports):
        if s is None:
            continue
        lift = GRAVITY + acc[k, 2]
        if lift <= 0.0:  # falling faster than g: no contact force can do that
            out[k] = -np.inf
            continue
        zmp = C[k, :2] - (C[k, 2] - s.z0) * acc[k, :2] / lift
        friction = (s.mu * lift - np.abs(acc[k, :2]).sum()) * (C[k, 2] - s.z0) / lift
        out[k] = min(float(np.min(s.b - s.A @ zmp)), float(friction))
    return out


def faults(com: np.ndarray, dt: float, supports) -> np.ndarray:
    """Frames that break eq (1) or whose COM acceleration exceeds ACCELERATION."""
    return _at_fault(np.asarray(com, float), dt, supports, 0.0, ACCELERATION + ACCELERATION_TOL)


def _at_fault(C: np.ndarray, dt: float, supports, margin: float, limit: float) -> np.ndarray:
    """Frames whose zero-moment point is less than `margin` inside the support or whose
    COM accelerates faster than `limit`."""
    return (balance_margins(C, dt, supports) < margin) | (
        np.linalg.norm(_accelerations(C, dt), axis=1) > limit
    )


def _windows(bad: np.ndarray, n: int) -> list[tuple[int, int]]:
    """Ranges [a, b] of frames to move: BALANCE_REACH frames around each run of bad frames (runs
    less than 4 frames apart are one), two frames at either end of the motion kept (its
    first and last postures are given). Windows may overlap."""
    runs: list[list[int]] = []
    for k in np.flatnonzero(bad):
        if runs and k - runs[-1][1] <= 3:
            runs[-1][1] = int(k)
        else:
            runs.append([int(k), int(k)])
    out = []
    for first, last in runs:
        a, b = max(2, first - BALANCE_REACH), min(n - 3, last + BALANCE_REACH)
        if a <= b:
            out.append((a, b))
    return out


def rebalanced_com(
    com: np.ndarray, dt: float, supports, reference: np.ndarray, tolerance: float, height_tolerance: float
) -> np.ndarray | None:
    """COM per frame (n, 3) moved (least squares, smoothly) around the frames out of
    balance or accelerating faster than ACCELERATION, so that every frame of those windows
    keeps its zero-moment point BALANCE_MARGIN inside its support and its acceleration within the
    bound, each moved frame within `tolerance` (m, per horizontal axis) and
    `height_tolerance` (m) of its `reference` (the COM curve), or no farther than it was.

    The heights first (a QP on the vertical accelerations alone), then the horizontal
    positions with those heights held; without the acceleration bound when that has no
    solution. A window where even balance alone cannot be restored (a frame of it on a
    single point or a segment, the support too far from the curve) keeps its frames.
    None when nothing moved."""
    C = np.asarray(com, float)
    bad = _at_fault(C, dt, supports, BALANCE_MARGIN, ACCELERATION)
    bad[[0, -1]] = False  # their accelerations are their neighbours'
    R = np.asarray(reference, float)
    out, moved = C.copy(), False
    for group in _overlapping(_windows(bad, len(C))):
        merged = (group[0][0], max(w[1] for w in group))
        # the group at once; if that fails (a frame of it cannot be rebalanced), each of
        # its windows alone, on the frames as the ones before left them
        if _moved(out, dt, supports, R, (tolerance, height_tolerance), merged):
            moved = True
        elif len(group) > 1:
            for window in group:
                moved |= _moved(out, dt, supports, R, (tolerance, height_tolerance), window)
    return out if moved else None


def _moved(out, dt, supports, R, tolerances, window) -> bool:
    """Frames of `window` in `out` rebalanced in place (see rebalanced_com); whether they
    were."""
    a, b = window
    trial = out.copy()
    dz = _vertical_qp(trial, dt, R, tolerances[1], a, b)
    if dz is not None:
        trial[a : b + 1, 2] += dz
    d = _window_qp(trial, dt, supports, R, tolerances[0], a, b, HORIZONTAL)
    if d is None:
        trial = out.copy()
        d = _window_qp(trial, dt, supports, R, tolerances[0], a, b, None)
    if d is None:
        return False
    trial[a : b + 1, :2] += d
    out[:] = trial
    return True


def _differences(a: int, b: int):
    """(frames a-1 .. b+1, D2, E): the second differences of displacements of frames
    a..b at those frames, and the displacement of each of those frames itself."""
    m = b - a + 1
    frames = range(a - 1, b + 2)  # every frame whose acceleration a move changes
    D2 = np.zeros((len(frames), m))
    E = np.zeros((len(frames), m))
    for i, k in enumerate(frames):
        for j, w in ((k - 1, 1.0), (k, -2.0), (k + 1, 1.0)):
            if a <= j <= b:
                D2[i, j - a] = w
        if a <= k <= b:
            E[i, k - a] = 1.0
    return frames, D2, E


def _box(gap: np.ndarray, tolerance: float):
    """Bounds on displacements that end within `tolerance` of the curve, or no farther."""
    return np.minimum(gap - tolerance, 0.0), np.maximum(gap + tolerance, 0.0)


def _vertical_qp(C, dt, R, tolerance, a, b):
    """Vertical displacements (m) of frames a..b bringing their vertical accelerations
    within VERTICAL; None when they already are, or cannot be."""
    frames, D2, _ = _differences(a, b)
    acc = _second_differences(C, dt)[list(frames), 2]
    if np.all(np.abs(acc) <= VERTICAL):
        return None
    G = np.vstack([D2, -D2]) / dt**2
    u = np.concatenate([VERTICAL - acc, VERTICAL + acc])
    m = b - a + 1
    lb, ub = _box(R[a : b + 1, 2] - C[a : b + 1, 2], tolerance)
    res = solve_qp(np.eye(m) + SMOOTHNESS * D2.T @ D2, np.zeros(m), G, u, None, None, lb, ub)
    return np.asarray(res.x, float) if res.ok else None


def _overlapping(windows: list[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    """Windows grouped where they overlap (or touch), in order."""
    groups: list[list[tuple[int, int]]] = []
    for w in windows:
        if groups and w[0] <= max(x[1] for x in groups[-1]) + 1:
            groups[-1].append(w)
        else:
            groups.append([w])
    return groups


def _window_qp(C, dt, supports, R, tolerance, a, b, acc_max):
    """Horizontal displacements (m, 2) of frames a..b, or None (see rebalanced_com);
    `acc_max` (m/s^2, None: none) bounds each horizontal axis's acceleration."""
    m = b - a + 1
    frames, D2, E = _differences(a, b)
    acc = _second_differences(C, dt)
    rows, rhs = [], []
    for i, k in enumerate(frames):
        s = supports[k]
        if s is None:
            return None
        lift = GRAVITY + acc[k, 2]
        if lift <= 0.0:
            return None
        h = (C[k, 2] - s.z0) / lift
        zmp0 = C[k, :2] - h * acc[k, :2]
        Z = E[i] - h * D2[i] / dt**2  # zmp displacement per displacement
        rows.append(np.hstack([s.A[:, :1] * Z, s.A[:, 1:] * Z]))
        rhs.append(s.b - BALANCE_MARGIN - s.A @ zmp0)
        A2 = D2[i] / dt**2
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            rows.append(np.hstack([sx * A2, sy * A2])[None, :])
            # the margin of balance_margins' friction slack (scaled by h there)
            rhs.append(np.array([s.mu * lift - BALANCE_MARGIN / h - sx * acc[k, 0] - sy * acc[k, 1]]))
        if acc_max is not None:
            zero = np.zeros(m)
            for axis, row in ((0, np.hstack([A2, zero])), (1, np.hstack([zero, A2]))):
                rows.append(np.vstack([row, -row]))
                rhs.append(np.array([acc_max - acc[k, axis], acc_max + acc[k, axis]]))
    G = np.vstack(rows)
    u = np.concatenate(rhs)
    Hq = np.eye(m) + SMOOTHNESS * D2.T @ D2
    H = np.block([[Hq, np.zeros((m, m))], [np.zeros((m, m)), Hq]])
    lb, ub = _box((R[a : b + 1, :2] - C[a : b + 1, :2]).T.ravel(), tolerance)  # x, then y
    res = solve_qp(H, np.zeros(2 * m), G, u, None, None, lb, ub)
    if not res.ok:
        return None
    x = np.asarray(res.x, float)
    return np.column_stack([x[:m], x[m:]])
