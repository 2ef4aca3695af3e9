"""Bench section `growth`: how a turn's cost grows with motion duration, collision pairs and
contacts (issue 15, "Cost growth"). Each figure comes with its growth exponent, the
least-squares slope of log(cost) against log(size) (1 = linear), and says whether it is
linear or better (exponent <= LINEAR).

- `growth.duration.CHARACTER` (exponent), `.ms_per_second_4x` (against 1x) and
  `.marginal_ms_per_second` (slope of a straight-line fit, its intercept the fixed cost):
  one move the game played (its MotionRequest,
  captured around planner.wholebody.motion.generate_motion during seeded Talos-HyQ turns) animated
  with its COM curve time-scaled 1x, 2x, 4x (the same Bezier control points and transition
  points, every piece and switch time stretched: the move is otherwise the same); extras:
  ms of generate_motion per second of motion and per frame at each.
- `growth.pairs.talos` (exponent of generate_motion ms per frame against pairs evaluated per
  collision query), `.per_frame` (against pairs evaluated per frame, all its queries) and
  `.near` (against near pairs per frame, those within the IK's influence distance, which
  become collision rows): the same Talos move with HyQ far away (5 m), where the game had it,
  and its base moved toward Talos's down to bodies within the influence distance; pairs
  counted by wrapping CollisionScene.query and the distance calls it makes (`PairCounter`),
  the collision code unchanged. Motions stopped before 90 % of the frames of the longest
  (their cost is the set-up's) are reported, not fitted.
- `growth.contacts.region` and `growth.contacts.2pac` (exponents of ms against the number
  of contacts): planner.centroidal.equilibrium.support_region for 1, 2, 3, 4, 6 flat contacts on the
  mat, and the transition + 2PAC stage (trajectory.plan, mode 2pac, as turn.com_curve calls
  it) for a move lifting one of 2, 3, 4, 6 contacts and putting it down 15 cm further.

Times are CPU seconds of this process (time.process_time; wall times in the points), each
size's runs interleaved with the others' (`interleaved_times`), so that other engineers'
load on the shared cores weighs on every point alike. 40 s on the 2-core machine when idle,
up to 90 s when it is shared: within the ~90 s budget, so it runs by default (alone:
`twister bench growth`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pinocchio as pin

from planner.bench import figure
from planner.centroidal import trajectory
from planner.centroidal.contacts import Contact, Phase, surface_contact
from planner.centroidal.equilibrium import support_region
from planner.centroidal.polytopes import box as _box, intersection
from planner.game import engine as game
from planner.wholebody import collision, motion
from planner.wholebody.collision import CollisionScene
from planner.wholebody.motion import generate_motion

LINEAR = 1.1  # an exponent up to this counts as linear (timing noise)
SCALES = (1.0, 2.0, 4.0)
REPEAT = 3  # generate_motion runs per point (median)
SEEDS = (0, 1, 2, 3)  # games searched for the captured moves
MAX_TURNS = 6


def growth_exponent(sizes, costs) -> float:
    """Least-squares slope of log(cost) against log(size): 1 for cost ~ size, 2 for size^2."""
    x = np.log(np.asarray(sizes, float))
    y = np.log(np.asarray(costs, float))
    if x.size < 2 or np.ptp(x) == 0.0:
        raise ValueError("growth_exponent: needs at least two distinct sizes")
    return float(np.polyfit(x, y, 1)[0])


def _verdict(exponent: float) -> str:
    if exponent < 0.0:
        return (
            f"the cost falls as the size grows (exponent {exponent:.2f}): it is not this size that drives it"
        )
    return (
        "linear or better" if exponent <= LINEAR else "worse than linear"
    ) + f" (exponent {exponent:.2f}; <= {LINEAR} counts as linear)"


# ---------------------------------------------------------------------------- pair counter


class PairCounter:
    """Counts collision queries and the pairs they evaluate (exact distance calls), by kind,
    by wrapping CollisionScene.query, CollisionScene._fixed_pair and the two distance entry
    points the query uses (planner.wholebody.collision._witness and pinocchio.computeDistance); the
    collision code itself is unchanged. Use as a context manager; counts add up across
    scenes."""

    def __init__(self):
        self.queries = 0
        self.evaluated = 0  # every exact distance computed inside a query
        self.fixed: dict = {}  # kind -> pairs against fixed bodies (obstacle, other)
        self.near: dict = {}  # kind -> near pairs (under the query's margin) returned
        self._depth = 0

    @property
    def per_query(self) -> float:
        return self.evaluated / self.queries if self.queries else 0.0

    def __enter__(self):
        self._saved = (
            collision.CollisionScene.query,
            collision.CollisionScene._fixed_pair,
            collision._witness,
            pin.computeDistance,
        )
        query, fixed_pair, witness, compute = self._saved
        counter = self

        def counted_query(scene, *args, **kwargs):
            counter.queries += 1
            counter._depth += 1
            try:
                result = query(scene, *args, **kwargs)
                for p in result.near:
                    counter.near[p.kind] = counter.near.get(p.kind, 0) + 1
                return result
            finally:
                counter._depth -= 1

        def counted_fixed(scene, ws, placements, a, fixed, k, kind):
            counter.fixed[kind] = counter.fixed.get(kind, 0) + 1
            return fixed_pair(scene, ws, placements, a, fixed, k, kind)

        def counted_witness(*args, **kwargs):
            if counter._depth:
                counter.evaluated += 1
            return witness(*args, **kwargs)

        def counted_compute(*args, **kwargs):
            if counter._depth:
                counter.evaluated += 1
            return compute(*args, **kwargs)

        collision.CollisionScene.query = counted_query
        collision.CollisionScene._fixed_pair = counted_fixed
        collision._witness = counted_witness
        pin.computeDistance = counted_compute
        return self

    def __exit__(self, *exc):
        (
            collision.CollisionScene.query,
            collision.CollisionScene._fixed_pair,
            collision._witness,
            pin.computeDistance,
        ) = self._saved
        return False


# ---------------------------------------------------------------------------- captured moves


def capture_moves(characters=("talos", "hyq"), seeds=SEEDS, max_turns=MAX_TURNS) -> dict:
    """character -> (MotionRequest, Motion, game state, seed, turn) of the first move of
    seeded Talos-HyQ games whose motion the game generated and that tracked (ok)."""

    found: dict = {}
    original = motion.generate_motion
    calls: list = []

    def capture(request, scene=None):
        m = original(request, scene=scene)
        calls.append((request, m))
        return m

    motion.generate_motion = capture
    try:
        for seed in seeds:
            state = game.new_game(("talos", "hyq"), seed)
            for turn in range(max_turns):
                if state["status"] != "playing" or all(c in found for c in characters):
                    break
                calls.clear()
                before = state
                state, record = game.play_turn(state)
                name = record["character"]
                if name in found or record["outcome"] == "fell":
                    continue
                played = [(r, m) for r, m in calls if m.ok and len(m.times) == len(record["motion"]["times"])]
                if played:
                    found[name] = (*played[-1], before, seed, turn)
            if all(c in found for c in characters):
                break
    finally:
        motion.generate_motion = original
    return found


def scaled_curve(curve, k: float):
    """The COM curve played k times slower: the same control points, every duration and
    switch time times k."""
    pieces = tuple(dataclasses.replace(p, duration=p.duration * k) for p in curve.pieces)
    return dataclasses.replace(curve, pieces=pieces, switch_times=np.asarray(curve.switch_times) * k)


def interleaved_times(fns, repeat: int) -> tuple[list[float], list[float]]:
    """(median wall s, median CPU s of this process) of each of `fns`, run in rounds (one call
    of each per round, after one warm-up call each), so that the load of the shared machine
    drifting during the measurement weighs on every point alike. The exponents use the CPU
    time: what other processes take of the cores does not enter it."""
    for fn in fns:
        fn()
    wall: list[list[float]] = [[] for _ in fns]
    cpu: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            cpu[i].append(time.process_time() - c0)
            wall[i].append(time.perf_counter() - w0)
    return [float(np.median(w)) for w in wall], [float(np.median(c)) for c in cpu]


def _time_motions(requests, repeat=REPEAT):
    """[(median wall s, median CPU s, Motion, PairCounter of one run)] of generate_motion
    on each request (a fresh CollisionScene per call, built outside the timed part)."""

    scenes = [_scene_for(r) for r in requests]
    motions: list = [None] * len(requests)

    def runner(i):
        def fn():
            scene = scenes[i]()
            motions[i] = generate_motion(requests[i], scene=scene)

        return fn

    # the scene is cheap next to a motion (its bodies are cached): timed with it
    wall, cpu = interleaved_times([runner(i) for i in range(len(requests))], repeat)
    out = []
    for i, r in enumerate(requests):
        with PairCounter() as counter:
            generate_motion(r, scene=scenes[i]())
        out.append((wall[i], cpu[i], motions[i], counter))
    return out


def _scene_for(request):
    return lambda: CollisionScene(request.character, request.obstacles, request.other)


def _duration_figures(moves):
    for name, (request, _m, _state, seed, turn) in moves.items():
        generate_motion(request)  # warm caches
        requests = [dataclasses.replace(request, curve=scaled_curve(request.curve, k)) for k in SCALES]
        rows = []
        for k, (w, c, m, _) in zip(SCALES, _time_motions(requests)):
            duration = float(m.times[-1])
            rows.append(
                {
                    "scale": k,
                    "duration_s": round(duration, 3),
                    "frames": len(m.times),
                    "cpu_ms": round(1e3 * c, 1),
                    "wall_ms": round(1e3 * w, 1),
                    "ms_per_second": round(1e3 * c / duration, 1),
                    "ms_per_frame": round(1e3 * c / len(m.times), 2),
                    "ok": m.ok,
                    "newton_iterations": m.quality.get("newton_iterations"),
                }
            )
        e = growth_exponent([r["duration_s"] for r in rows], [r["cpu_ms"] for r in rows])
        yield figure(
            f"growth.duration.{name}",
            round(e, 2),
            "exponent",
            target=f"<= {LINEAR}",
            linear=e <= LINEAR,
            note=_verdict(e) + " (CPU ms of generate_motion against the "
            "motion's duration; ms per second and per frame are CPU ms)",
            points=rows,
            problem=f"the move {name} played in seeded game {seed}, turn {turn}, "
            "its COM curve time-scaled 1x, 2x, 4x",
        )
        yield figure(
            f"growth.duration.{name}.ms_per_second_4x",
            rows[-1]["ms_per_second"],
            "ms",
            baseline="1x",
            baseline_value=rows[0]["ms_per_second"],
            clock="CPU",
        )
        # total = fixed + marginal * duration, least squares: why the exponent is under 1
        marginal, fixed = np.polyfit([r["duration_s"] for r in rows], [r["cpu_ms"] for r in rows], 1)
        yield figure(
            f"growth.duration.{name}.marginal_ms_per_second",
            round(float(marginal), 1),
            "ms",
            fixed_ms=round(float(fixed), 1),
            clock="CPU",
            note="slope and intercept of a straight-line fit of CPU ms against duration: "
            "the cost of a second more of the same move, and what does not scale with it",
        )


def _moved_other(q_other, q_me, gap):
    """HyQ's q with its base moved on the line toward Talos's base, `gap` m short of it
    (horizontal distance between the bases); None: the game's own placement."""
    q = np.array(q_other, float)
    if gap is None:
        return q
    d = np.asarray(q_me[:2]) - q[:2]
    q[:2] = np.asarray(q_me[:2]) - gap * d / np.linalg.norm(d)
    return q


GAPS = (5.0, None, 1.2, 1.1, 1.0, 0.9)  # m between the bases (None: as in the game)
# share of the frames a motion must reach to count (one stopped at once is its set-up cost, not a
# per-frame one)
TRACKED = 0.9


def _pairs_figures(moves):
    if "talos" not in moves:
        return
    request, _m, state, seed, turn = moves["talos"]
    oname, oq = request.other
    rows = []
    others = [_moved_other(oq, request.q_start, gap) for gap in GAPS]
    requests = [dataclasses.replace(request, other=(oname, q)) for q in others]
    for q, (w, cpu, m, c) in zip(others, _time_motions(requests)):
        base_gap = float(np.linalg.norm(q[:2] - np.asarray(request.q_start[:2])))
        frames = len(m.times)
        rows.append(
            {
                "base_gap_m": round(base_gap, 3),
                "frames": frames,
                "ok": m.ok,
                "reason": m.reason[:60],
                "min_distance_other_m": round(float(m.quality["min_distance_other"]), 3),
                "queries": c.queries,
                "pairs_per_query": round(c.per_query, 2),
                "other_pairs_per_query": round(c.fixed.get("other", 0) / max(c.queries, 1), 2),
                "near_other_per_query": round(c.near.get("other", 0) / max(c.queries, 1), 3),
                "pairs_per_frame": round(c.evaluated / frames, 1),
                "queries_per_frame": round(c.queries / frames, 2),
                "near_pairs_per_frame": round(sum(c.near.values()) / frames, 2),
                "newton_iterations": m.quality.get("newton_iterations"),
                "ms_per_frame": round(1e3 * cpu / frames, 2),
                "wall_ms_per_frame": round(1e3 * w / frames, 2),
            }
        )
    full = max(r["frames"] for r in rows)
    kept = [r for r in rows if r["frames"] >= TRACKED * full]
    for key, suffix, what in (
        ("pairs_per_query", "", "pairs evaluated per collision query"),
        ("pairs_per_frame", ".per_frame", "pairs evaluated per frame (all its queries)"),
        (
            "near_pairs_per_frame",
            ".near",
            "near pairs per frame (within the influence distance: "
            "the IK's collision rows, self pairs included)",
        ),
    ):
        e = growth_exponent([r[key] for r in kept], [r["ms_per_frame"] for r in kept])
        yield figure(
            f"growth.pairs.talos{suffix}",
            round(e, 2),
            "exponent",
            target=f"<= {LINEAR}",
            linear=e <= LINEAR,
            note=_verdict(e) + f" (ms per frame against {what}; "
            f"over the {len(kept)} motions tracked through {100 * TRACKED:.0f} % of their frames; "
            "CPU ms)",
            points=rows,
            problem=f"Talos's move of seeded game {seed}, turn {turn}, with HyQ 5 m away, where "
            "the game had it, and its base moved toward Talos's (base gaps in the points)",
        )


# ---------------------------------------------------------------------------- contacts


def flat_phase(n: int, radius: float = 0.3):
    """n sole-sized contacts flat on the mat, on a circle (Twister dots under hands and feet)."""

    ang = 2 * np.pi * np.arange(n) / n + 0.3
    return Phase(
        tuple(
            surface_contact(f"e{i}", np.eye(3), [radius * np.cos(a), radius * np.sin(a), 0.0], 0.1, 0.05, 0.6)
            for i, a in enumerate(ang)
        )
    )


def _step_problem(n: int, mass: float):
    """A move lifting contact n-1 of flat_phase(n) and putting it 15 cm outward: phases,
    kinematic polytopes (one box per contact, intersected), start and goal COM."""

    ph = flat_phase(n)
    c = ph.contacts[-1]
    out = c.translation / np.linalg.norm(c.translation)
    moved = Contact(c.effector, c.rotation, c.translation + 0.15 * out, c.local_points, c.friction)
    lifted = ph.without(c.effector)
    phases = [ph, lifted, lifted.with_contact(moved)]

    def K(p):
        return intersection(
            [_box(x.translation + [-0.8, -0.8, 0.5], x.translation + [0.8, 0.8, 1.0]) for x in p.contacts]
        )

    centre = np.mean([x.translation for x in lifted.contacts], axis=0)
    start = np.r_[centre[:2], 0.75]
    goal = np.r_[np.mean([x.translation for x in phases[-1].contacts], axis=0)[:2], 0.75]
    return phases, [K(p) for p in phases], start, goal


def _contact_figures():
    mass = 90.0
    counts = (1, 2, 3, 4, 6)
    phases = [flat_phase(n) for n in counts]
    wall, cpu = interleaved_times([lambda ph=ph: support_region(ph, mass) for ph in phases], 30)
    rows = [
        {"contacts": n, "ms": round(1e3 * c, 3), "wall_ms": round(1e3 * w, 3)}
        for n, w, c in zip(counts, wall, cpu)
    ]
    e = growth_exponent([r["contacts"] for r in rows], [r["ms"] for r in rows])
    yield figure(
        "growth.contacts.region",
        round(e, 2),
        "exponent",
        target=f"<= {LINEAR}",
        linear=e <= LINEAR,
        note=_verdict(e),
        points=rows,
        clock="CPU",
        problem="planner.centroidal.equilibrium.support_region, n flat sole contacts on the mat, mass 90 kg",
    )
    rows, plans = [], []
    for n in (2, 3, 4, 6):
        phases_n, K, start, goal = _step_problem(n, mass)

        def plan(phases=phases_n, K=K, start=start, goal=goal):
            return trajectory.plan(
                phases,
                start,
                K,
                mass,
                mode="2pac",
                goals=[None, None, goal],
                timing=trajectory.Timing(),
                strict=True,
            )

        try:
            curve = plan()
        except (ValueError, AssertionError) as exc:
            rows.append({"contacts": n, "failed": str(exc)[:80]})
            continue
        rows.append({"contacts": n, "mode": curve.mode, "duration_s": round(curve.duration, 2)})
        plans.append(plan)
    wall, cpu = interleaved_times(plans, 20)
    for r, w, c in zip([r for r in rows if "mode" in r], wall, cpu):
        r.update(ms=round(1e3 * c, 3), wall_ms=round(1e3 * w, 3))
    timed = [r for r in rows if "ms" in r]
    e = growth_exponent([r["contacts"] for r in timed], [r["ms"] for r in timed])
    yield figure(
        "growth.contacts.2pac",
        round(e, 2),
        "exponent",
        target=f"<= {LINEAR}",
        linear=e <= LINEAR,
        note=_verdict(e),
        points=rows,
        problem="trajectory.plan(mode 2pac, strict) as turn.com_curve calls it: lift one of n "
        "flat contacts and put it down 15 cm outward (n = contacts before the move)",
    )


def run():
    yield from _contact_figures()
    moves = capture_moves()
    missing = [c for c in ("talos", "hyq") if c not in moves]
    if missing:
        # a silent section would read as "nothing to report": say what could not be measured
        raise RuntimeError(f"growth: no played move of {', '.join(missing)} captured from the seeded games")
    yield from _duration_figures(moves)
    yield from _pairs_figures(moves)
