"""Bench section `motion`: whole-body IK speed and the paper's Table 5 protocol.

- `ik.frame.CHARACTER` (us per IK frame, Newton iterations and collision queries included)
  and `motion.per_second.CHARACTER` (ms per second of animation at 50 Hz) on a 2PAC step;
  the paper's Twister scenario took 2000 ms per second of animation;
- `qp.ik.CHARACTER.BACKEND` (us): one per-frame IK QP on daqp and on proxsuite;
- `posture.CHARACTER` (ms): a target posture (solve_posture) as the contact planner asks;
- `table5.with.N`, `table5.without.N` (%): random feasible transitions of Talos with N
  active contacts (feet, then hands on the mat), a transition point and 2PAC curve with or
  without the kinematic constraints, success when the whole motion is tracked within the
  test tolerances (planner.wholebody.motion's acceptance: COM 1 cm, stance drift 1 mm, touch-down
  5 mm, no collision, joint limits). Paper: 97 / 88 / 73 % with, 77 / 67 / 42 % without.
  As many problems as fit in the time box; the count is reported with each figure.
"""

from __future__ import annotations

import re
import time
from typing import Any

import numpy as np
import pinocchio as pin

from planner.bench import figure
from planner.centroidal import trajectory
from planner.centroidal.contacts import Contact, Phase, surface_contact
from planner.centroidal.kinematics import effector_contact, phase_polytope
from planner.centroidal.polytopes import Polytope
from planner.centroidal.settings import JOINT_SPEED_SHARE
from planner.characters import load_character
from planner.game.contact_planner import com_region, static_com_target
from planner.solvers import solve_qp
from planner.wholebody import ik
from planner.wholebody.collision import mat_obstacle
from planner.wholebody.ik import solve_posture
from planner.wholebody.motion import MotionRequest, generate_motion

PAPER_MS_PER_SECOND = 2000.0
PAPER_TABLE5 = {"with": {2: 97.0, 3: 88.0, 4: 73.0}, "without": {2: 77.0, 3: 67.0, 4: 42.0}}
TABLE5_BUDGET = 110.0  # s for the Table 5 protocol (the section must end within 3 min)


def _setup():
    def reference_phase(ch):
        data = ch.model.createData()
        pin.framesForwardKinematics(ch.model, data, ch.q_ref)
        return Phase(tuple(effector_contact(ch, e, data) for e in ch.reference_contacts))

    return load_character, mat_obstacle(2.5, 2.5, 0.02), reference_phase


def _step(name, effector, offset, mat, reference_phase, speed=1.0):
    ch = load_character(name)
    p1 = reference_phase(ch)
    c = p1.contact(effector)
    moved = Contact(
        effector, c.rotation, c.translation + np.asarray(offset, float), c.local_points, c.friction
    )
    phases = [p1, p1.without(effector), p1.with_contact(moved)]
    K = [phase_polytope(name, p) for p in phases]
    c0 = pin.centerOfMass(ch.model, ch.model.createData(), ch.q_ref).copy()
    goal_com = static_com_target(phases[-1], K[-1], ch.mass, c0)
    goal = solve_posture(name, ch.q_ref, phases[-1], com_target=goal_com, obstacles=[mat])
    curve = trajectory.plan(
        phases,
        c0,
        K,
        ch.mass,
        mode="2pac",
        goals=[None, None, goal_com],
        timing=trajectory.Timing(speed=speed),
    )
    return ch, phases, goal, MotionRequest(name, ch.q_ref, curve=curve, q_goal=goal.q, obstacles=[mat])


def _speed_figures(mat, reference_phase):
    moves = {"talos": ("right_foot", [0.2, -0.03, 0.0]), "hyq": ("lf_foot", [0.12, 0.02, 0.0])}
    for name, (effector, offset) in moves.items():
        ch, phases, goal, request = _step(name, effector, offset, mat, reference_phase)
        generate_motion(request)  # warm caches
        runs = []
        for _ in range(5):
            t0 = time.perf_counter()
            m = generate_motion(request)
            runs.append(time.perf_counter() - t0)
        best = float(np.median(runs))
        duration = float(m.times[-1])
        yield figure(
            f"ik.frame.{name}",
            round(1e6 * best / len(m.times), 1),
            "us",
            frames=len(m.times),
            newton_iterations=m.quality["newton_iterations"],
            motion_ok=m.ok,
        )
        yield figure(
            f"motion.per_second.{name}",
            round(1e3 * best / duration, 1),
            "ms",
            baseline="paper Twister, 2 s per s of animation",
            baseline_value=PAPER_MS_PER_SECOND,
            target=50.0,
        )

        # one per-frame QP, captured from the IK, on both backends
        captured = []
        original = ik.solve_qp

        def capture(*args, **kwargs):
            if not captured:
                captured.append((args, kwargs))
            return original(*args, **kwargs)

        ik.solve_qp = capture
        try:
            generate_motion(request)
        finally:
            ik.solve_qp = original
        args, kwargs = captured[0]
        for backend in ("daqp", "proxsuite"):
            times = []
            for _ in range(50):
                t0 = time.perf_counter()
                r = solve_qp(*args, **dict(kwargs, backend=backend))
                times.append(time.perf_counter() - t0)
            yield figure(
                f"qp.ik.{name}.{backend}",
                round(1e6 * float(np.median(times)), 1),
                "us",
                variables=int(args[0].shape[0]),
                status=r.status,
            )

        # the target posture the contact planner asks for
        K = phase_polytope(name, phases[-1])
        com = static_com_target(phases[-1], K, ch.mass, goal.com)
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            r = solve_posture(name, ch.q_ref, phases[-1], com_target=com, obstacles=[mat])
            times.append(time.perf_counter() - t0)
        yield figure(
            f"posture.{name}",
            round(1e3 * float(np.median(times)), 1),
            "ms",
            ok=r.ok,
            iterations=r.iterations,
            target=30.0,
        )


# ---------------------------------------------------------------------------- Table 5


def _random_problem(rng, n_contacts, mat, reference_phase):
    """A feasible transition of Talos: a start posture on n contacts (feet, then the left and
    the right hand flat on the mat), one of them moved 5 to 20 cm. None when the random
    draw is not feasible (no static COM in reach, or no whole-body posture)."""

    ch = load_character("talos")
    phase = reference_phase(ch)
    # feet jittered
    for e in ("left_foot", "right_foot"):
        c = phase.contact(e)
        d = np.r_[rng.uniform(-0.04, 0.04, 2), 0.0]
        phase = phase.with_contact(Contact(e, c.rotation, c.translation + d, c.local_points, c.friction))
    # COM regions, as the contact planner hands them to the IK: the posture chooses the COM
    # height (a hand on the mat lowers it). Hands are put down one at a time, as in a game,
    # each posture solved from the previous one.
    q, start = ch.q_ref, None
    placed = [("left_hand", 1.0), ("right_hand", -1.0)][: n_contacts - 2]
    for k in range(len(placed) + 1):
        if k > 0:
            e, side = placed[k - 1]
            spec = ch.effector(e)
            pos = np.array([rng.uniform(0.35, 0.5), side * rng.uniform(0.18, 0.33), 0.0])
            phase = phase.with_contact(surface_contact(e, np.eye(3), pos, *spec.half_size, spec.friction))
        elif placed:
            continue
        region = com_region(phase, phase_polytope("talos", phase), ch.mass)
        if region is None:
            return None
        start = solve_posture("talos", q, phase, com_polytope=region, obstacles=[mat])
        if not start.ok:
            return None
        q = start.q
    effector = phase.effectors[rng.integers(len(phase))]
    c = phase.contact(effector)
    angle = rng.uniform(0, 2 * np.pi)
    step = rng.uniform(0.05, 0.2) * np.array([np.cos(angle), np.sin(angle), 0.0])
    moved = Contact(effector, c.rotation, c.translation + step, c.local_points, c.friction)
    phases = [phase, phase.without(effector), phase.with_contact(moved)]
    region3 = com_region(phases[-1], phase_polytope("talos", phases[-1]), ch.mass)
    if region3 is None:
        return None
    goal = solve_posture("talos", start.q, phases[-1], com_polytope=region3, obstacles=[mat])
    if not goal.ok:
        return None
    return phases, start, goal


def _attempt(problem, kinematic: bool, mat) -> tuple[bool, str, np.ndarray | None]:
    phases, start, goal = problem
    ch = load_character("talos")
    if kinematic:
        K = [phase_polytope("talos", p) for p in phases]
    else:
        free = Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.full(6, 10.0))
        K = [free] * len(phases)
    # the game's time law (section 6.4.2): the move lasts as long as the joints need to go
    # from the start to the goal posture, not only as long as the COM and effector travel
    share = float(ch.config.get("motion", {}).get("joint_speed_share", JOINT_SPEED_SHARE))
    timing = trajectory.Timing(
        configuration_time=trajectory.configuration_time(ch.model, start.q, goal.q, joint_share=share)
    )
    try:
        curve = trajectory.plan(
            phases, start.com, K, ch.mass, mode="2pac", goals=[None, None, goal.com], timing=timing
        )
    except (ValueError, AssertionError) as exc:
        return False, f"no curve: {exc}", None
    m = generate_motion(MotionRequest("talos", start.q, curve=curve, q_goal=goal.q, obstacles=[mat]))
    return m.ok, m.reason, curve.transition_points


def table5(
    mat=None,
    reference_phase=None,
    budget: float | None = TABLE5_BUDGET,
    problems: int | None = None,
    seed: int = 5,
) -> dict:
    """Run the Table 5 protocol until `budget` seconds pass or every N has `problems`
    feasible problems. Returns {N: {"problems", "draws", "with", "without", "changed",
    "reasons": {"with": {...}, "without": {...}}}} (success counts, not percentages)."""
    if mat is None:
        _, mat, reference_phase = _setup()
    rng = np.random.default_rng(seed)
    counts: dict[int, dict[str, Any]] = {
        n: {
            "problems": 0,
            "with": 0,
            "without": 0,
            "draws": 0,
            "changed": 0,
            "reasons": {"with": {}, "without": {}},
        }
        for n in (2, 3, 4)
    }
    t0 = time.perf_counter()

    def more(n):
        if budget is not None and time.perf_counter() - t0 >= budget:
            return False
        return problems is None or counts[n]["problems"] < problems

    while any(more(n) for n in (2, 3, 4)):
        for n in (2, 3, 4):
            if not more(n):
                continue
            c = counts[n]
            c["draws"] += 1
            problem = _random_problem(rng, n, mat, reference_phase)
            if problem is None:
                continue
            c["problems"] += 1
            points: dict = {}
            for mode, kin in (("with", True), ("without", False)):
                ok, why, points[mode] = _attempt(problem, kin, mat)
                c[mode] += ok
                if not ok:
                    key = re.sub(r"\s*[\d.]+\s*(cm|mm|s)?$", "", why.split(" (")[0].split(":")[0])[:60]
                    c["reasons"][mode][key] = c["reasons"][mode].get(key, 0) + 1
            # did the kinematic constraints change the transition points at all?
            if (
                points["with"] is None
                or points["without"] is None
                or np.max(np.abs(points["with"] - points["without"])) > 1e-3
            ):
                c["changed"] += 1
    return counts


def _table5_figures(mat, reference_phase, budget=TABLE5_BUDGET, seed=5):
    counts = table5(mat, reference_phase, budget=budget, seed=seed)
    for mode in ("with", "without"):
        for n in (2, 3, 4):
            c = counts[n]
            pct = 100.0 * c[mode] / c["problems"] if c["problems"] else float("nan")
            yield figure(
                f"table5.{mode}.{n}",
                round(pct, 1),
                "%",
                baseline=f"paper Table 5 ({mode} kinematic constraints)",
                baseline_value=PAPER_TABLE5[mode][n],
                problems=c["problems"],
                draws=c["draws"],
                kinematics_changed_points=c["changed"],
                failures=c["reasons"][mode],
            )


def run():
    load_character, mat, reference_phase = _setup()
    yield from _speed_figures(mat, reference_phase)
    yield from _table5_figures(mat, reference_phase)
