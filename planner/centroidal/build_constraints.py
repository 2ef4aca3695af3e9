"""Build a character's kinematic COM constraints offline (paper section 4.2).

`twister build-constraints CHARACTER` samples whole-body configurations uniformly within the
joint limits, keeps the self-collision-free ones and records, for every effector, the centre
of mass expressed in that effector's contact frame (see `planner.centroidal.kinematics` for the frame
convention). The convex hull of each cloud is stored as inequalities `K c <= k` and vertices
in `characters/<file>` (the TOML's `[kinematics] file`).

One collision-free sample serves every effector: the COM of a configuration expressed in each
contact frame is the COM the character would have with that effector flat on the mat, so the
samples are drawn once and recorded for all effectors.

Hulls of a million samples have thousands of facets; transition QPs stack one polytope per
contact, so each hull is replaced by an outer approximation made of at most `--max-facets` of
its own supporting planes (greedy cutting planes, below). Every sample stays inside; the
approximation's largest distance outside the exact hull is measured and stored.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.centroidal.settings import (
    CHUNK,
    DEFAULT_MAX_FACETS,
    DEFAULT_SAMPLES,
    DEFAULT_SEED,
    DEFAULT_TOLERANCE,
    FACET_MERGE_TOL,
    HULL_INSIDE_TOL,
    MIN_FACETS,
    REDUNDANT_TOL,
    VERTEX_DIGITS,
)
from planner.characters import CHARACTERS_DIR, Character, load_character
from planner.solvers import solve_qp

FORMAT_VERSION = 1
POINT_FRAME = (
    "point contact frame: origin at the foot's contact point (a foot sphere's lowest "
    "point along the base z), axes of the base (heading frame at run time)"
)
SURFACE_FRAME = "surface contact frame: the effector's contact frame, z = contact normal"


# ----------------------------------------------------------------------------------------
# sampling


@dataclass(frozen=True)
class SamplingSpace:
    """Which configuration coordinates are drawn, and between which bounds."""

    idx_q: np.ndarray  # coordinates of q drawn uniformly
    lower: np.ndarray
    upper: np.ndarray
    joint_names: tuple[str, ...]

    def draw(self, q0: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
        Q = np.tile(q0, (n, 1))
        Q[:, self.idx_q] = rng.uniform(self.lower, self.upper, size=(n, self.idx_q.size))
        return Q


def sampling_space(character: Character) -> SamplingSpace:
    """Actuated 1-dof joints within their limits; the root stays at identity.

    The COM expressed in a contact frame does not depend on where the base is, so the base
    is not sampled. The limits are the model's, as narrowed by the TOML's
    `[model] joint_limits` (applied by the character loader, so IK uses the same ones).
    """
    model = character.model
    idx, lo, hi, names = [], [], [], []
    for j in range(2, model.njoints):
        joint = model.joints[j]
        name = model.names[j]
        if joint.nq != 1 or joint.nv != 1:
            raise ValueError(
                f"joint {name!r} ({joint.shortname()}) has nq={joint.nq}: only "
                "1-dof joints below the root can be sampled"
            )
        a = float(model.lowerPositionLimit[joint.idx_q])
        b = float(model.upperPositionLimit[joint.idx_q])
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(
                f"joint {name!r} has no finite limits [{a}, {b}]: add them in "
                "the character's [model] joint_limits"
            )
        idx.append(joint.idx_q)
        lo.append(a)
        hi.append(b)
        names.append(name)
    return SamplingSpace(np.array(idx, int), np.array(lo), np.array(hi), tuple(names))


def base_configuration(character: Character) -> np.ndarray:
    return pin.neutral(character.model)


def com_in_contact_frames(character: Character, data: pin.Data) -> np.ndarray:
    """COM in each effector's contact frame, shape (n_effectors, 3), after forward kinematics.

    Surface effector: the contact frame itself. Point effector: origin at the foot's contact
    point, axes of the base (joint 1), since a point contact does not fix the foot's
    orientation. A spherical foot's contact point is its lowest point along the base's z
    (the mat normal at run time, when the base stands on the heading frame), wherever the
    shin points: the point the planner puts on the dot (planner.centroidal.kinematics).
    """
    com = data.com[0]
    base_R = data.oMi[1].rotation
    out = np.empty((len(character.effectors), 3))
    for k, spec in enumerate(character.effectors.values()):
        M = data.oMf[spec.frame_id]
        if spec.is_surface:
            out[k] = M.rotation.T @ (com - M.translation)
        else:
            out[k] = base_R.T @ (com - spec.contact_points(M, base_R[:, 2])[0])
    return out


def _sample_chunk(
    character: Character, space: SamplingSpace, seed: int, chunk: int, n: int, keep_configurations: bool
):
    model, geom = character.model, character.collision_model
    data = model.createData()
    gdata = pin.GeometryData(geom)
    rng = np.random.default_rng([seed, chunk])
    Q = space.draw(base_configuration(character), rng, n)
    coms, kept_q = [], []
    for q in Q:
        if pin.computeCollisions(model, data, geom, gdata, q, True):
            continue
        pin.centerOfMass(model, data, q, False)
        pin.updateFramePlacements(model, data)
        coms.append(com_in_contact_frames(character, data))
        if keep_configurations:
            kept_q.append(q)
    n_eff = len(character.effectors)
    coms = np.array(coms).reshape(-1, n_eff, 3)  # type: ignore[assignment]  # the list becomes its array
    # the list becomes its array
    kept_q = np.array(kept_q).reshape(-1, model.nq) if keep_configurations else None  # type: ignore[assignment]
    return chunk, n, coms, kept_q


_WORKER: dict = {}


def _worker_init(name: str):
    character = load_character(name)
    _WORKER["character"] = character
    _WORKER["space"] = sampling_space(character)


def _worker_task(task):
    seed, chunk, n, keep = task
    return _sample_chunk(_WORKER["character"], _WORKER["space"], seed, chunk, n, keep)


@dataclass
class Samples:
    """Collision-free samples: `com[i, k]` is sample i's COM in effector k's contact frame."""

    effectors: tuple[str, ...]
    drawn: int
    com: np.ndarray  # (kept, n_effectors, 3)
    configurations: np.ndarray | None  # (kept, nq) when asked for
    seconds: float
    workers: int

    @property
    def kept(self) -> int:
        return int(self.com.shape[0])


def sample(
    name: str,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    workers: int = 1,
    keep_configurations: bool = False,
    progress=None,
) -> Samples:
    """Draw `samples` configurations and keep the collision-free ones.

    The result depends on (samples, seed) only, not on `workers`: chunk i of CHUNK samples is
    drawn from rng(seed, i) and the chunks are reassembled in order.
    """
    if samples < 1:
        raise ValueError(f"--samples must be positive, got {samples}")
    if workers < 1:
        raise ValueError(f"--workers must be positive, got {workers}")
    character = load_character(name)
    sizes = [min(CHUNK, samples - s) for s in range(0, samples, CHUNK)]
    tasks = [(seed, i, n, keep_configurations) for i, n in enumerate(sizes)]
    results = {}
    t0 = time.perf_counter()
    done = kept = 0

    def record(res):
        nonlocal done, kept
        results[res[0]] = res
        done += res[1]
        kept += res[2].shape[0]
        if progress is not None:
            progress(done, samples, kept, time.perf_counter() - t0)

    if workers == 1 or len(tasks) == 1:
        space = sampling_space(character)
        for seed_, i, n, keep in tasks:
            record(_sample_chunk(character, space, seed_, i, n, keep))
    else:
        # fork shares the already loaded model; elsewhere each worker loads it once
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        with mp.get_context(method).Pool(min(workers, len(tasks)), _worker_init, (name,)) as pool:
            for res in pool.imap_unordered(_worker_task, tasks):
                record(res)
    ordered = [results[i] for i in range(len(tasks))]
    com = np.concatenate([r[2] for r in ordered])
    Q = np.concatenate([r[3] for r in ordered]) if keep_configurations else None
    return Samples(tuple(character.effectors), samples, com, Q, time.perf_counter() - t0, workers)


# ----------------------------------------------------------------------------------------
# hulls


@dataclass
class Hull:
    """Exact convex hull: unit-normal facets `A x <= b` (duplicates merged) and vertices."""

    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray


def convex_hull(points: np.ndarray, merge_tol: float = FACET_MERGE_TOL) -> Hull:
    from scipy.spatial import ConvexHull  # ~0.1 s to import: only building needs it

    points = np.asarray(points, float)
    if points.shape[0] < 4:
        raise ValueError(
            f"only {points.shape[0]} collision-free samples: too few for a 3D hull (raise --samples)"
        )
    hull = ConvexHull(points)
    A = hull.equations[:, :3]
    b = -hull.equations[:, 3]
    norms = np.linalg.norm(A, axis=1)
    A, b = A / norms[:, None], b / norms
    A, b = merge_facets(A, b, merge_tol)
    return Hull(A, b, points[hull.vertices])


def merge_facets(A: np.ndarray, b: np.ndarray, tol: float = FACET_MERGE_TOL):
    """Merge rows of a unit-normal H-representation that describe the same plane.

    qhull triangulates coplanar facets; the triangles share one plane. Rows within `tol`
    (normal and offset) collapse onto one; the larger offset is kept so nothing is cut off.
    """
    order = np.lexsort((b, A[:, 2], A[:, 1], A[:, 0]))
    keep_A, keep_b = [], []  # type: ignore[var-annotated]
    for i in order:
        for k in range(len(keep_A) - 1, max(-1, len(keep_A) - 8), -1):
            if np.all(np.abs(keep_A[k] - A[i]) <= tol) and abs(keep_b[k] - b[i]) <= tol:
                keep_b[k] = max(keep_b[k], b[i])
                break
        else:
            keep_A.append(A[i])
            keep_b.append(b[i])
    return np.array(keep_A), np.array(keep_b)


def _box_directions() -> np.ndarray:
    """The 26 directions of a cube's faces, edges and corners."""
    d = np.array(
        [[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
        float,
    )
    return d / np.linalg.norm(d, axis=1)[:, None]


def halfspace_vertices(A: np.ndarray, b: np.ndarray, interior: np.ndarray) -> np.ndarray:
    from scipy.spatial import HalfspaceIntersection  # ~0.1 s to import: only building needs it

    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), interior)
    V = hs.intersections
    # intersections lists a vertex once per triple of planes through it
    return np.unique(np.round(V, VERTEX_DIGITS), axis=0)


@dataclass
class Reduced:
    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray
    excess: float  # largest distance of a vertex outside the exact hull (m)


def reduce_hull(
    hull: Hull, max_facets: int = DEFAULT_MAX_FACETS, tolerance: float = DEFAULT_TOLERANCE
) -> Reduced:
    """Outer approximation of `hull` with at most `max_facets` supporting planes.

    Starts from the 26 supporting planes of the cube's face, edge and corner directions, then
    repeatedly finds the approximation's vertex farthest outside the exact hull and adds the
    exact-hull facet it violates most, until `max_facets` planes or `tolerance` is reached.
    Each plane supports the hull (it touches a sample), so the approximation contains every
    sample and never cuts into the hull. An exact hull with no more than `max_facets`
    facets is returned unchanged.
    """
    if hull.A.shape[0] <= max_facets:
        return Reduced(hull.A.copy(), hull.b.copy(), hull.vertices.copy(), 0.0)
    if max_facets < MIN_FACETS:
        raise ValueError(f"--max-facets must be at least {MIN_FACETS}, got {max_facets}")
    interior = hull.vertices.mean(axis=0)
    D = _box_directions()
    A = D.copy()
    b = (hull.vertices @ D.T).max(axis=0)
    while True:
        V = halfspace_vertices(A, b, interior)
        viol = V @ hull.A.T - hull.b  # (n_vertices, n_facets)
        worst = viol.max(axis=1)
        i = int(np.argmax(worst))
        if worst[i] <= tolerance or A.shape[0] >= max_facets:
            break
        f = int(np.argmax(viol[i]))
        A = np.vstack([A, hull.A[f]])
        b = np.append(b, hull.b[f])
    A, b = _drop_redundant(A, b, V)
    excess = max(_distance_to_hull(v, hull) for v in V)
    return Reduced(A, b, V, float(excess))


def _drop_redundant(A, b, V, tol=REDUNDANT_TOL):
    """Rows no vertex of the polytope lies on bound nothing."""
    tight = np.any(np.abs(V @ A.T - b) <= tol * max(1.0, np.abs(b).max()), axis=0)
    return A[tight], b[tight]


def _distance_to_hull(v: np.ndarray, hull: Hull) -> float:
    if np.all(hull.A @ v <= hull.b + HULL_INSIDE_TOL):
        return 0.0

    res = solve_qp(np.eye(3), -v, hull.A, hull.b)
    if not res.ok:
        # fall back to the facet bound (a lower bound of the distance)
        return float(np.max(hull.A @ v - hull.b))
    return float(np.linalg.norm(res.x - v))


# ----------------------------------------------------------------------------------------
# data file


def output_path(character: Character, out: str | os.PathLike | None = None) -> Path:
    if out is not None:
        return Path(out)
    try:
        fname = character.config["kinematics"]["file"]
    except KeyError:
        raise ValueError(f"{character.source}: [kinematics] file is missing (the data file name)") from None
    return CHARACTERS_DIR / fname


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


def build(
    name: str,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    workers: int = 1,
    max_facets: int = DEFAULT_MAX_FACETS,
    tolerance: float = DEFAULT_TOLERANCE,
    keep_configurations: bool = False,
    progress=None,
):
    """Sample, hull and reduce. Returns (arrays for the .npz, Samples)."""
    character = load_character(name)
    space = sampling_space(character)
    s = sample(name, samples, seed, workers, keep_configurations, progress)
    t0 = time.perf_counter()
    arrays: dict = {}
    per_effector = {}
    for k, (ename, spec) in enumerate(character.effectors.items()):
        hull = convex_hull(s.com[:, k])
        red = reduce_hull(hull, max_facets, tolerance)
        arrays[f"{ename}.A"] = red.A
        arrays[f"{ename}.b"] = red.b
        arrays[f"{ename}.vertices"] = red.vertices
        arrays[f"{ename}.hull_vertices"] = hull.vertices
        per_effector[ename] = {
            "kind": spec.kind,
            "frame": spec.frame,
            "parent_frame": spec.parent_frame,
            "frame_convention": SURFACE_FRAME if spec.is_surface else POINT_FRAME,
            "sphere_radius": spec.sphere_radius,
            "exact_hull_facets": int(hull.A.shape[0]),
            "exact_hull_vertices": int(hull.vertices.shape[0]),
            "facets": int(red.A.shape[0]),
            "excess_m": red.excess,
        }
    hull_seconds = time.perf_counter() - t0
    model_cfg = character.config["model"]
    settings = {
        "format": FORMAT_VERSION,
        "character": character.name,
        "sampling": "uniform within joint limits, root at identity; one collision-free sample "
        "is recorded for every effector",
        "collision": "pinocchio.computeCollisions, convex-hull geometries, disabled pairs removed, "
        "stop at first collision",
        "collision_pairs": len(character.collision_model.collisionPairs),
        "joints": list(space.joint_names),
        "lower": space.lower.tolist(),
        "upper": space.upper.tolist(),
        "chunk": CHUNK,
        "max_facets": max_facets,
        "tolerance_m": tolerance,
        "reduction": "outer approximation by supporting planes of the exact hull (26 box "
        "directions, then greedy worst-vertex cuts); contains every sample",
        "effectors": per_effector,
        "workers": s.workers,
        "sampling_seconds": round(s.seconds, 2),
        "hull_seconds": round(hull_seconds, 2),
        "versions": {d: _version(d) for d in ("pin", "coal", "example-robot-data", "scipy")},
    }
    source = {
        "robot": model_cfg["robot"],
        "reference_state": model_cfg.get("reference_state"),
        "nq": character.model.nq,
        "mass": character.mass,
        "toml": character.source.name,
    }
    arrays.update(
        effectors=np.array(s.effectors),
        samples=np.int64(s.drawn),
        kept=np.int64(s.kept),
        seed=np.int64(seed),
        settings=np.array(json.dumps(settings)),
        date=np.array(_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")),
        source_model=np.array(json.dumps(source)),
    )
    return arrays, s


def write(path: Path, arrays: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------------------
# command line


class _Progress:
    def __init__(self, name, stream=None, every=2.0):
        self.name, self.every = name, every
        self.stream = sys.stderr if stream is None else stream
        self.last = -math.inf
        self.tty = self.stream.isatty()

    def __call__(self, done, total, kept, elapsed):
        now = time.perf_counter()
        if now - self.last < self.every and done < total:
            return
        self.last = now
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        msg = (
            f"{self.name}: {done}/{total} samples ({100.0 * done / total:.0f}%), "
            f"{kept} collision-free ({100.0 * kept / max(done, 1):.1f}%), "
            f"{elapsed:.0f} s elapsed, ~{left:.0f} s left"
        )
        end = "\r" if self.tty and done < total else "\n"
        print(msg, end=end, file=self.stream, flush=True)


def add_arguments(parser) -> None:
    parser.add_argument("character", help="character name (a TOML file in characters/)")
    parser.add_argument(
        "--samples",
        type=int,
        default=DEFAULT_SAMPLES,
        help=f"configurations to draw (default {DEFAULT_SAMPLES})",
    )
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="random seed")
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="processes to sample with (default: all cores)",
    )
    parser.add_argument("--out", default=None, help="output .npz (default: characters/<[kinematics] file>)")
    parser.add_argument(
        "--max-facets",
        type=int,
        default=DEFAULT_MAX_FACETS,
        help=f"facets per effector polytope (default {DEFAULT_MAX_FACETS})",
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help="stop reducing once the approximation is within this distance "
        f"(m) of the exact hull (default {DEFAULT_TOLERANCE})",
    )


def main(args) -> int:
    try:
        character = load_character(args.character)
        path = output_path(character, args.out)
        if args.max_facets < MIN_FACETS:
            raise ValueError(f"--max-facets must be at least {MIN_FACETS}, got {args.max_facets}")
        if not args.tolerance >= 0:
            raise ValueError(f"--tolerance must be >= 0, got {args.tolerance}")
        arrays, s = build(
            args.character,
            args.samples,
            args.seed,
            args.workers,
            args.max_facets,
            args.tolerance,
            progress=_Progress(args.character),
        )
    except (KeyError, ValueError) as exc:
        print(f"twister build-constraints: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    write(path, arrays)
    settings = json.loads(str(arrays["settings"]))
    print(
        f"{args.character}: {s.kept}/{s.drawn} collision-free samples in {s.seconds:.1f} s "
        f"({s.workers} workers), hulls in {settings['hull_seconds']:.1f} s -> {path}",
        file=sys.stderr,
    )
    for ename, e in settings["effectors"].items():
        print(
            f"  {ename}: exact hull {e['exact_hull_facets']} facets -> {e['facets']} "
            f"(excess {1000 * e['excess_m']:.1f} mm)",
            file=sys.stderr,
        )
    return 0
