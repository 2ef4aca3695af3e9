"""Bench section `transition`: transition QPs, a 10-phase 2PAC trajectory, and the
dynamic validity of random Twister-like moves (paper sections 8.1 and 8.2)."""

from __future__ import annotations

import importlib.util
import time

import numpy as np
import pinocchio as pin

from planner.bench import figure, median_time
from planner.centroidal.contacts import Phase, point_contact, surface_contact
from planner.centroidal.equilibrium import dynamic_margins, support_region, wrench_equality
from planner.centroidal.kinematics import phase_polytope, reference_phase
from planner.centroidal.polytopes import box as _box, intersection
from planner.centroidal.settings import CUT_FROM_GENERATORS
from planner.centroidal.trajectory import plan, two_pac
from planner.centroidal.transition import TransitionInfeasible, chain_transitions, qp6, qp13
from planner.centroidal.validation import validate
from planner.characters import load_character
from planner.solvers import solve_qp

MOVES = 200
PAPER_QP6_US = 200.0  # section 8.1.1: 0.2 ms per QP (6)
PAPER_QP13_US = 1000.0  # "less than 1 ms in the worst case (6 contacts)"
PAPER_10PHASES_MS = 10.0  # "less than 10 ms for a sequence of 10 contact phases" with (13)
PAPER_TWISTER_PCT = 82.0  # Table 3


def _characters_ready() -> bool:
    return all(
        importlib.util.find_spec(m) is not None
        for m in ("planner.characters", "planner.centroidal.kinematics")
    )


# ---------------------------------------------------------------------------
# random Twister-like moves on a character (a stand-in for the contact planner)


class Player:
    """A character's contacts and rest COM, moved by random Twister-like turns."""

    def __init__(self, name: str, rng):
        self.name = name
        self.character = load_character(name)
        self.mass = self.character.mass
        self.reference = (
            reference_phase(name),
            pin.centerOfMass(
                self.character.model, self.character.model.createData(), self.character.q_ref
            ).copy(),
        )
        self.phase, self.com = self.reference
        self.rng = rng
        self.resets = 0

    def polytope(self, phase):
        return phase_polytope(self.name, phase)

    def _contact(self, effector, position):
        spec = self.character.effector(effector)
        R = self.phase.contacts[0].rotation  # heading of the stance
        if spec.is_surface:
            return surface_contact(effector, R, position, spec.half_size[0], spec.half_size[1], spec.friction)
        return point_contact(effector, R, position, spec.friction)

    def _draw(self):
        rng, ph = self.rng, self.phase
        e = str(rng.choice(self.character.effector_names))
        others = [c.translation for c in ph.contacts if c.effector != e]
        if e in ph.effectors:
            if len(ph) <= 1:
                return None
            lifted = ph.without(e)
            if rng.uniform() < 0.2 and len(lifted) >= 2:
                return [ph, lifted]
            old = ph.contact(e).translation
            pos = old + np.r_[rng.uniform(-0.3, 0.3, 2), 0.0]
        else:
            lifted = ph
            pos = np.r_[self.com[:2] + rng.uniform(-0.7, 0.7, 2), 0.0]
        if any(np.linalg.norm(pos - o) < 0.15 for o in others):
            return None  # a Twister dot holds one hand or foot
        new = self._contact(e, pos)
        return [ph, lifted, lifted.with_contact(new)] if lifted is not ph else [ph, ph.with_contact(new)]

    def move(self, attempts: int = 200):
        """A random turn; a player with no feasible turn left starts a new game."""
        try:
            return self._move(attempts)
        except RuntimeError:
            self.phase, self.com = self.reference
            self.resets += 1
            return self._move(attempts)

    def _move(self, attempts: int):
        """A feasible random turn: (phases, polytopes, start COM, rest goal COM, transitions).

        Like a contact planner it only proposes turns with a quasi-static solution, and
        with support regions of non-zero area (a quadruped on two point feet balances on
        a line only), and rests at the end a few centimetres inside the support region.
        """

        for _ in range(attempts):
            phases = self._draw()
            if phases is None:
                continue
            regions = [support_region(ph, self.mass) for ph in phases[1:]]
            if any(_area(r.vertices) < MIN_REGION_AREA for r in regions):
                continue
            K = [self.polytope(ph) for ph in phases]
            try:
                tr = chain_transitions(phases, self.com, K, self.mass)
            except TransitionInfeasible:
                continue
            if any(t.slack > 0 for t in tr):
                continue
            goal = _rest_point(regions[-1], K[-1], tr[-1].point)
            if goal is None:
                continue
            start = self.com
            self.phase, self.com = phases[-1], goal
            return phases, K, start, goal, tr
        raise RuntimeError(f"no feasible random move found for {self.name}")


MIN_REGION_AREA = 0.005  # m^2
REST_MARGINS = (0.04, 0.02, 0.0)  # m inside the support region, as a contact planner would


def _area(v: np.ndarray) -> float:
    if len(v) < 3:
        return 0.0
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _rest_point(region, K, near):
    """The COM nearest `near` inside K and the support region shrunk by a margin."""

    for m in REST_MARGINS:
        C = np.vstack([region.A, K.A])
        u = np.concatenate([region.a - m * np.linalg.norm(region.A, axis=1), K.b])
        r = solve_qp(2.0 * np.eye(3), -2.0 * np.asarray(near), C, u)
        if r.ok:
            return r.x.copy()
    return None


# ---------------------------------------------------------------------------
# figures


def _qp6_problem():
    """A real Talos transition if the character data exist, else a double of the same size."""

    if _characters_ready():
        try:
            p = Player("talos", np.random.default_rng(0))
            ph = p.phase
            region = support_region(ph.without(ph.effectors[-1]), p.mass)
            return region, p.polytope(ph), p.com, "talos foot lift"
        except Exception:  # data files may not be built yet
            pass
    feet = Phase(
        tuple(
            surface_contact(n, np.eye(3), [0.0, y, 0.0], 0.1, 0.05, 0.6) for n, y in (("l", 0.1), ("r", -0.1))
        )
    )
    region = support_region(feet.without("r"), 60.0)
    K = intersection([_box([-0.4, -0.4, 0.6], [0.4, 0.4, 0.95])] * 12)  # 72 rows
    return region, K, np.array([0.0, 0.0, 0.85]), "double"


def _qp6_figures():
    region, K, c, what = _qp6_problem()
    rows = region.A.shape[0] + K.A.shape[0] + 1
    for backend in ("daqp", "proxsuite"):
        us = 1e6 * median_time(lambda: qp6(region.A, region.a, K, c, backend=backend), 300)
        name = "transition.qp6" if backend == "daqp" else f"transition.qp6.{backend}"
        yield figure(
            name,
            round(us, 1),
            "us",
            baseline="paper",
            baseline_value=PAPER_QP6_US,
            target="<= 50",
            problem=f"{what}, 4 variables, {rows} inequalities",
        )


def _ring(n: int) -> Phase:
    ang = 2 * np.pi * np.arange(n) / max(n, 1) + 0.3
    return Phase(
        tuple(
            surface_contact(f"e{i}", np.eye(3), [0.15 * np.cos(a), 0.15 * np.sin(a), 0.0], 0.08, 0.04, 0.6)
            for i, a in enumerate(ang)
        )
    )


def _qp13_figures():
    for n in range(1, 7):
        ph = _ring(n)
        # kinematic polytope: one 6-face box per contact (eq (4)), centred over the ring
        K = intersection(
            [_box(c.translation + [-0.6, -0.6, 0.5], c.translation + [0.6, 0.6, 1.0]) for c in ph.contacts]
        )
        c_prev = np.array([0.3, 0.2, 0.8])
        times = {}
        for method in ("direct", "auto"):

            def solve(method=method):
                return qp13(*wrench_equality(ph, 60.0), K, c_prev, method=method)

            times[method] = 1e6 * median_time(solve, 200)
        used = "cutting planes" if 16 * n >= CUT_FROM_GENERATORS else "the direct QP"
        yield figure(
            f"transition.qp13.{n}",
            round(times["auto"], 1),
            "us",
            baseline="paper",
            baseline_value=PAPER_QP13_US,
            target="<= 150" if n == 6 else "<= 300",
            problem=f"{n} surface contacts, {3 + 16 * n + 1} variables, constraints built in the loop, "
            f"solved by {used} (the default)",
        )
        yield figure(
            f"transition.qp13.{n}.direct",
            round(times["direct"], 1),
            "us",
            target="report",
            problem=f"the same, as one QP in [c, beta, s] (ratio: cutting planes or default / direct "
            f"{times['auto'] / times['direct']:.2f})",
        )


def _trajectory_figures():
    if not _characters_ready():
        return

    for name in ("hyq", "talos"):
        rng = np.random.default_rng(1)
        p = Player(name, rng)
        phases, start = [p.phase], p.com
        while len(phases) < 10:
            phases += p.move()[0][1:]
        phases = phases[:10]
        for dynamics, suffix in ((False, ""), (True, ".dynamic_switches")):

            def run_once():
                K = [p.polytope(ph) for ph in phases]
                return plan(phases, start, K, p.mass, dynamics=dynamics)

            ms = 1e3 * median_time(run_once, 40, warmup=3)
            label = "trajectory.10phases" + ("" if name == "hyq" else f".{name}") + suffix
            yield figure(
                label,
                round(ms, 2),
                "ms",
                baseline="paper",
                baseline_value=PAPER_10PHASES_MS,
                target="<= 5",
                problem=f"{name}, 10 phases, QP (13) transitions, "
                f"switch times {'with' if dynamics else 'without'} eq (1) checks",
            )


def _validity_figures():
    if not _characters_ready():
        return

    for name in ("talos", "hyq"):
        p = Player(name, np.random.default_rng(2))
        valid = total = 0
        worst = []
        t0 = time.perf_counter()
        for _ in range(MOVES):
            phases, K, start, goal, tr = p.move()
            goals = [None] * (len(phases) - 1) + [goal]
            curve = two_pac(
                phases, start, K, tr, goals, margins=lambda ph, c, a: dynamic_margins(ph, c, a, p.mass)
            )
            rep = validate(curve, p.mass, rate=200.0)
            valid += int(rep.valid.sum())
            total += rep.valid.size
            worst.append(rep.ratio)
        yield figure(
            f"validity.{name}",
            round(100.0 * valid / total, 2),
            "%",
            baseline="paper twister",
            baseline_value=PAPER_TWISTER_PCT,
            target=">= 95",
            moves=MOVES,
            moves_fully_valid=int(sum(r == 1.0 for r in worst)),
            restarts=p.resets,
            source="this section's random Twister-like moves, COM curve only; the game's "
            "own moves, frame by frame, are section game's game.frames_valid",
            seconds=round(time.perf_counter() - t0, 1),
        )


def run():
    yield from _qp6_figures()
    yield from _qp13_figures()
    yield from _trajectory_figures()
    yield from _validity_figures()
