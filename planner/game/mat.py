"""The Twister mat: dot layout (JSON-ready), dot queries, and which dots another body blocks.

Layout: `rows` rows along the mat's long axis x (row 0 at the -x end, where player 0 starts)
by one column per colour along y (red at -y ... green at +y), all on one square lattice of
pitch `spacing`, centred on the world origin, top face at z = 0.  A dot is the disc of
radius `dot_radius` around its centre; an effector "on a dot" has its contact frame origin
at the dot centre.

Defaults (game options, see game.default_options): spacing 0.36 m, radius 0.13 m; why:
planner.game.settings (DEFAULT_SPACING, DEFAULT_DOT_RADIUS).

The mat as a collision body is a thin box whose top face is z = 0; it extends
`floor_margin` beyond the printed mat so that a knee touching the floor next to the mat
is a fall as well.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from planner.game.settings import DEFAULT_FLOOR_MARGIN, ROWS, STANCE_TIE_DIGITS, THICKNESS

COLOURS = ("red", "yellow", "blue", "green")


def layout(
    spacing: float,
    dot_radius: float,
    rows: int = ROWS,
    colours: tuple[str, ...] = COLOURS,
    floor_margin: float = DEFAULT_FLOOR_MARGIN,
) -> dict:
    """The mat as JSON-ready data (the `mat` field of the game state)."""
    ncol = len(colours)
    dots = []
    for c, colour in enumerate(colours):
        for r in range(rows):
            x = (r - (rows - 1) / 2.0) * spacing
            y = (c - (ncol - 1) / 2.0) * spacing
            dots.append(
                {
                    "id": dot_id(colour, r),
                    "colour": colour,
                    "row": r,
                    "column": c,
                    "position": [float(x), float(y), 0.0],
                }
            )
    return {
        "rows": rows,
        "columns": list(colours),
        "dot_radius": float(dot_radius),
        "spacing": float(spacing),
        "half_size": [rows * spacing / 2.0, ncol * spacing / 2.0],
        "floor_margin": float(floor_margin),
        "thickness": THICKNESS,
        "dots": dots,
    }


def dot_id(colour: str, row: int) -> str:
    return f"{colour}-{row}"


def dot_table(mat: dict) -> dict[str, dict]:
    return {d["id"]: d for d in mat["dots"]}


def dot_position(mat: dict, dot: str) -> np.ndarray:
    for d in mat["dots"]:
        if d["id"] == dot:
            return np.array(d["position"], float)
    raise KeyError(dot)


def dots_of_colour(mat: dict, colour: str) -> list[dict]:
    return [d for d in mat["dots"] if d["colour"] == colour]


def collision_extents(mat: dict) -> tuple[float, float, float]:
    """(half_x, half_y, thickness) of the mat's collision box, floor margin included."""
    hx, hy = mat["half_size"]
    m = mat.get("floor_margin", 0.0)
    return hx + m, hy + m, mat.get("thickness", THICKNESS)


def occupied_dots(state: dict) -> dict[str, tuple[int, str]]:
    """dot id -> (player index, effector) for every effector of a game state in contact."""
    out = {}
    for p in state["players"]:
        for e, d in p["contacts"].items():
            if d is not None:
                out[d] = (p["index"], e)
    return out


def nearest_dots(mat: dict, points: np.ndarray) -> list[str]:
    """Id of the dot whose centre is nearest (in xy) to each point."""
    centres = np.array([d["position"] for d in mat["dots"]])[:, :2]
    ids = [d["id"] for d in mat["dots"]]
    out = []
    for p in np.atleast_2d(points):
        out.append(ids[int(np.argmin(np.linalg.norm(centres - p[:2], axis=1)))])
    return out


def blocked_dots(
    mat: dict, dots: list[str], model, collision_model, q, height: float, clearance: float = 0.0
) -> set[str]:
    """Dots whose column (the disc extruded from z = 0 up to `height`) a body touches.

    The body is a character (model, collision model) in posture q: the other player.
    A dot is blocked when any of its collision geometries comes within `clearance` of
    the column: the player stands on it, or hangs over it.  A bounding-sphere test
    discards far geometry before the exact coal distance query.
    """
    return blocked_by(placed_geometries(model, collision_model, q), mat, dots, height, clearance)


def placed_geometries(model, collision_model, q) -> list:
    """The character's collision geometries in posture q, each with its bounding sphere,
    for blocked_by: placing them once serves every dot a turn asks about (the geometry data
    alone is a millisecond for Talos)."""
    data = model.createData()
    gdata = pin.GeometryData(collision_model)
    pin.updateGeometryPlacements(model, data, collision_model, gdata, np.asarray(q, float))
    placed = []
    for k, go in enumerate(collision_model.geometryObjects):
        M = gdata.oMg[k]
        geom = go.geometry
        if geom.aabb_radius <= 0.0:
            geom.computeLocalAABB()
        centre = M.rotation @ np.array(geom.aabb_center) + M.translation
        placed.append((geom, coal.Transform3s(M.rotation, M.translation), centre, float(geom.aabb_radius)))
    return placed


def blocked_by(placed: list, mat: dict, dots: list[str], height: float, clearance: float = 0.0) -> set[str]:
    """blocked_dots for geometries already placed (placed_geometries)."""
    r = float(mat["dot_radius"])
    column = coal.Cylinder(r, height)
    table = dot_table(mat)
    blocked = set()
    for dot in dots:
        c = np.array(table[dot]["position"], float)
        tf_col = coal.Transform3s(np.eye(3), c + np.array([0.0, 0.0, height / 2.0]))
        for geom, tf, centre, radius in placed:
            # bounding sphere vs column: far geometry costs no exact query
            if (
                np.hypot(centre[0] - c[0], centre[1] - c[1]) > r + radius + clearance
                or centre[2] - radius > height + clearance
                or centre[2] + radius < -clearance
            ):
                continue
            req = coal.DistanceRequest()
            res = coal.DistanceResult()
            if coal.distance(geom, tf, column, tf_col, req, res) <= clearance:
                blocked.add(dot)
                break
    return blocked


def stance_on_dots(offsets_xy, mat: dict, rows: range, end: int, taken=frozenset()):
    """Put a stance on dots: the lattice translation that moves every offset (k, 2) to a
    distinct free dot of `rows` with the least total squared displacement.

    Ties go to the stance nearest the mat's `end` (-1: the -x end, +1: the +x end), then
    nearest the long axis, then to +y.  Returns (dot ids in offset order, translation xy),
    or None when no placement exists.
    """
    offsets = np.asarray(offsets_xy, float).reshape(-1, 2)
    table = [d for d in mat["dots"] if d["row"] in rows and d["id"] not in taken]
    if len(table) < len(offsets):
        return None
    from scipy.optimize import linear_sum_assignment  # ~0.1 s to import: only a new game's stance needs it

    centres = np.array([d["position"][:2] for d in table])
    s = mat["spacing"]
    # Optimal stances put some offset on a dot or halfway between two: try those
    # translations, assign offsets to distinct dots, then refit the translation.
    shifts = [np.zeros(2)] + [np.array(v) * s / 2.0 for v in ((1, 0), (0, 1), (1, 1))]
    best = None
    for o in offsets:
        for c in centres:
            for sh in shifts:
                t = c + sh - o
                cost_m = np.sum((centres[None, :, :] - (offsets + t)[:, None, :]) ** 2, axis=2)
                rows_i, pick = linear_sum_assignment(cost_m)
                chosen = centres[pick]
                t_fit = (chosen - offsets).mean(axis=0)
                cost = float(np.sum((chosen - offsets - t_fit) ** 2))
                key = (
                    round(cost / (s * s), STANCE_TIE_DIGITS),
                    round(-end * t_fit[0], STANCE_TIE_DIGITS),
                    round(abs(t_fit[1]), STANCE_TIE_DIGITS),
                    round(-t_fit[1], STANCE_TIE_DIGITS),
                )
                if best is None or key < best[0]:
                    best = (key, [table[j]["id"] for j in pick], t_fit)
    if best is None:
        return None
    return best[1], best[2]
