"""Bench section `croc`: our one-step COM trajectory against the authors' successor method.

The baseline is `computeCOMTraj` of hpp-bezier-com-traj (Fernbach, Tonneau et al., "CROC":
one Bezier curve over the whole move, continuous-time constraints on its control points),
the tool a user would pick instead of 2PAC. Like hpp-centroidal-dynamics in section
`equilibrium`, it loads only with LD_LIBRARY_PATH pointing at its cmeel prefix when the
process starts, and `planner/` must not import it: it runs in a child process (`run_croc`)
that times itself and sends back its curves sampled where we ask.

Problems (the same one-step transitions for both):

- `game`: the moves played in seeded Talos-HyQ games (GAMES x TURNS turns). While a turn is
  played, the arguments of every `turn.com_curve` call are kept; the call whose curve is the
  played move's record (`rec["com_curve"]`) gives the move's phases, start COM, kinematic
  polytopes, goal COM, timing law and cost, exactly as the engine built them; the played
  curve is the one checked. Ours, timed, is com_curve's first call on those arguments,
  `trajectory.plan(mode="2pac", strict=True)` (transition points by QP (13), then the 2PAC
  curve with its swing placed where eq (1) holds), or, for a move com_curve played by its
  quasi-static detour (`detours`), `turn.com_curve` itself (the failed 2PAC try, then the
  detour); `ours_com_curve_ms` alongside is `turn.com_curve` whole (with its own 200 Hz
  validation of the curve, which theirs has no counterpart of).
- `random`: random Twister-like steps of section `transition`'s Player (RANDOM_STEPS per
  character, one seed); ours is `trajectory.plan(mode="2pac")` with the goal at rest.

Their problem, built from ours (`croc_case`): one ContactData per phase, its Equilibrium
given the phase's contact points (the 4 sole corners of a Talos foot or hand, the one point
of a HyQ foot), their normals, the phase's friction (one coefficient per phase: the
smallest of its contacts'; all are 0.6), 4 generators per cone, the double description
(the library's default representation); the phase's kinematic polytope (the same
A c <= b as ours); start COM and goal COM at rest (position, velocity, acceleration fixed
at both ends: the flags INIT_POS|INIT_VEL|INIT_ACC|END_POS|END_VEL|END_ACC, one free
control point, a degree-6 curve); the phase durations of our curve (its switch times) as
their timings (a phase ours spends no time in gets MIN_PHASE, see their_durations); no
angular momentum (2PAC's assumption too); the default cost (squared acceleration) and
solver (quadprog), continuous formulation (time step -1). Their time is setting the
contacts (the double description of every phase) plus computeCOMTraj, as ours includes
building its constraints; `theirs_solve_ms` is computeCOMTraj alone. With both ends at
rest the library implements one free control point only (TWO_FREE_VAR and more raise
"Current constraints set are not implemented"), and it does not search timings: a
problem it fails on our timings counts as its failure.
Differences left: both take the same contact points (a surface contact is its 4 corners for
both), but their 4 friction rays per point lie at 45 degrees between tangents the library
picks (diagonals of the world x-y axes on the flat mat), ours along the contact frame's x
and y axes (the character's heading), and the checker's along world x and y: three inner
linearisations of the same cone. Their contact switches are fixed by the timings given,
while ours places the switch times itself (theirs gets ours, so it solves a problem whose
timing was chosen for our curve). Ours starts from the static region's transition points;
theirs optimises the one free control point of its curve for least squared acceleration.

Figures (medians over problems), for all problems, then suffixed `.game`, `.random`,
`.talos`, `.hyq`, `.game.talos`, ... for each source and character:
- transition.croc.time_ratio: ours / theirs per problem, each the median of REPEAT runs
  after WARMUP, both in this run (ours in this process, theirs in the child);
  `ratio_2pac_only` alongside leaves out the game moves played by the detour;
- transition.croc.ours_ms, .theirs_ms (and ours_com_curve_ms, ours_2pac_only_ms,
  theirs_solve_ms as extras);
- transition.croc.success: share of problems each returns a curve for (value ours,
  baseline_value theirs); a problem ours fails gives theirs 1 s per phase;
- transition.croc.validity: share of valid samples (value ours, baseline_value theirs),
  SAMPLES evenly spaced
  times per curve (both ends included), eq. (1) at each with the contacts active there
  (a switch instant belongs to the next phase), checked by one independent checker for
  both: planner.bench.physics.force_residual (its own force LP, cones about the mat
  normal with rays along world x and y), valid when the residual is <= its RESIDUAL_TOL;
  `curves_fully_valid` alongside. Only problems both solved enter validity.
"""

from __future__ import annotations

import statistics

import numpy as np

from planner.bench import cmeel_environment, figure, median_time, run_child
from planner.bench.physics import RESIDUAL_TOL, force_residual
from planner.bench.transition import Player
from planner.centroidal.trajectory import plan
from planner.game import engine as game, turn

GAMES = 2
TURNS = 10
RANDOM_STEPS = 20  # per character
SAMPLES = 100
REPEAT = 5
WARMUP = 2
CHARACTERS = ("talos", "hyq")
MIN_PHASE = 0.02  # s: the shortest timing their problem gets for a phase


# ---------------------------------------------------------------------------
# the library in a child process

_WORKER = r"""
import json, os, sys, time, statistics
# The libraries may print on stdout: keep fd 1 for them (sent to stderr) and answer on a
# duplicate of the original stdout.
answer = os.fdopen(os.dup(1), "w")
os.dup2(2, 1)
import numpy as np
import ndcurves  # noqa: registers the Bezier curve class computeCOMTraj returns
import hpp_bezier_com_traj as b
from hpp_centroidal_dynamics import Equilibrium, EquilibriumAlgorithm, SolverLP

req = json.load(sys.stdin)
F = b.ConstraintFlag
FLAGS = F.INIT_POS | F.INIT_VEL | F.INIT_ACC | F.END_POS | F.END_VEL | F.END_ACC
PP = EquilibriumAlgorithm.EQUILIBRIUM_ALGORITHM_PP


def problem(case):
    pd = b.ProblemData()
    pd.GIWCrepresentation_ = b.GIWCRepresentation.DOUBLE_DESCRIPTION
    pd.constraints_.flag_ = FLAGS
    pd.useAngularMomentum_ = False
    for ph in case["phases"]:
        eq = Equilibrium("croc", case["mass"], 4, SolverLP.SOLVER_LP_QPOASES, False, 10, False)
        eq.setNewContacts(np.array(ph["points"], float), np.array(ph["normals"], float),
                          ph["mu"], PP)
        cd = b.ContactData(eq)
        cd.setKinematicConstraints(np.array(ph["A"], float), np.array(ph["b"], float))
        pd.addContact(cd)
    pd.c0_ = np.array(case["c0"], float)
    pd.c1_ = np.array(case["c1"], float)
    for name in ("dc0_", "dc1_", "ddc0_", "ddc1_"):
        setattr(pd, name, np.zeros(3))
    return pd


def solve(case, pd=None):
    if pd is None:
        pd = problem(case)
    return b.computeCOMTraj(pd, np.array(case["Ts"], float), -1.0)


def median_time(fn, repeat, warmup):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


out = []
for case in req["cases"]:
    res = {}
    try:
        r = solve(case)
        res["success"] = bool(r.success)
        if req.get("timing", True):
            res["time"] = median_time(lambda: solve(case), req["repeat"], req["warmup"])
            pd = problem(case)
            res["solve_time"] = median_time(lambda: solve(case, pd), req["repeat"], req["warmup"])
        if r.success:
            c = r.c_of_t
            ts = np.array(case["times"], float)
            ts = np.clip(ts, c.min(), c.max())
            res["com"] = [list(map(float, c(t))) for t in ts]
            res["acc"] = [list(map(float, c.derivate(t, 2))) for t in ts]
            res["vel_ends"] = [list(map(float, c.derivate(c.min(), 1))),
                               list(map(float, c.derivate(c.max(), 1)))]
            res["acc_ends"] = [list(map(float, c.derivate(c.min(), 2))),
                               list(map(float, c.derivate(c.max(), 2)))]
            res["duration"] = float(c.max() - c.min())
            res["degree"] = int(c.degree)
    except Exception as exc:  # the library raises RuntimeError on bad input
        res = {"success": False, "error": str(exc)}
    out.append(res)
json.dump(out, answer)
answer.close()
"""


def croc_environment() -> dict | None:
    """Environment letting a child process load hpp_bezier_com_traj, or None."""
    return cmeel_environment("libhpp-bezier-com-traj")


def run_croc(
    cases: list[dict], repeat: int = REPEAT, warmup: int = WARMUP, timing: bool = True, timeout: float = 900.0
):
    """Run computeCOMTraj on `cases` (see croc_case); returns (results, None) or (None, reason)."""
    env = croc_environment()
    if env is None:
        return None, "hpp-bezier-com-traj is not installed (no cmeel.prefix/lib with it)"
    payload = {"cases": cases, "repeat": repeat, "warmup": warmup, "timing": timing}
    return run_child(_WORKER, payload, env, "hpp-bezier-com-traj", timeout)


def their_durations(durations) -> np.ndarray:
    """Our phase durations, each at least MIN_PHASE (taken from the longest phase).

    2PAC may switch at the very start or end of its curve, leaving a phase no time; the
    library rejects a zero timing, and leaving the phase out would put the curve's end
    (or start) under the neighbouring phase's constraints, where ours has the phase its
    instant belongs to."""
    d = np.asarray(durations, float).copy()
    short = d < MIN_PHASE
    if short.any():
        k = int(np.argmax(d))
        d[k] -= float((MIN_PHASE - d[short]).sum())
        d[short] = MIN_PHASE
    return d


def croc_case(phases, K, c0, c1, durations, mass: float, times) -> dict:
    """Our one-step problem in computeCOMTraj's terms (see the module docstring);
    `durations` are the timings it gets (their_durations of ours)."""
    out = []
    for ph, k in zip(phases, K):
        pts = ph.points()
        normals = np.vstack([np.tile(c.normal, (len(c.local_points), 1)) for c in ph.contacts])
        out.append(
            {
                "points": pts.tolist(),
                "normals": normals.tolist(),
                "mu": float(min(c.friction for c in ph.contacts)),
                "A": np.asarray(k.A, float).tolist(),
                "b": np.asarray(k.b, float).tolist(),
            }
        )
    return {
        "phases": out,
        "mass": float(mass),
        "c0": np.asarray(c0, float).tolist(),
        "c1": np.asarray(c1, float).tolist(),
        "Ts": [float(d) for d in durations],
        "times": [float(t) for t in times],
    }


# ---------------------------------------------------------------------------
# the independent check, the same for both curves


def phase_durations(curve) -> np.ndarray:
    return np.diff(np.concatenate([[0.0], np.asarray(curve.switch_times, float), [curve.duration]]))


def sample_times(duration: float, n: int = SAMPLES) -> np.ndarray:
    return np.linspace(0.0, duration, n)


def active_phase(durations, times) -> np.ndarray:
    """Index of the phase active at each time (a switch instant belongs to the next phase)."""
    switches = np.cumsum(durations)[:-1]
    return np.searchsorted(switches, np.asarray(times, float), side="right")


def sample_validity(phases, durations, times, coms, accs, mass: float) -> np.ndarray:
    """eq. (1) at each sample with the contacts active there: physics.force_residual."""

    idx = active_phase(durations, times)
    out = np.empty(len(times), bool)
    for k, (i, c, a) in enumerate(zip(idx, coms, accs)):
        ph = phases[min(int(i), len(phases) - 1)]
        pts = ph.points()
        mus = np.concatenate([np.full(len(ct.local_points), ct.friction) for ct in ph.contacts])
        out[k] = force_residual(pts, mus, np.asarray(c, float), np.asarray(a, float), mass) <= RESIDUAL_TOL
    return out


# ---------------------------------------------------------------------------
# problems


def _same_curve(curve, rec_curve) -> bool:
    pieces = rec_curve["pieces"]
    if len(pieces) != len(curve.pieces):
        return False
    # pieces of another degree (a curve planned for another draw) are another curve
    return all(
        np.shape(p.points) == np.shape(q["control_points"])
        and np.allclose(p.points, q["control_points"], atol=1e-12, rtol=0.0)
        and abs(p.duration - q["duration"]) <= 1e-12
        for p, q in zip(curve.pieces, pieces)
    )


def game_problems(games: int = GAMES, turns: int = TURNS) -> tuple[list[dict], dict]:
    """The moves played in seeded Talos-HyQ games, with the com_curve arguments behind them."""

    original = turn.com_curve
    calls: list = []

    def spy(*args, **kwargs):
        res = original(*args, **kwargs)
        calls.append((args, kwargs, res[0]))
        return res

    problems, info = [], {"moves": 0, "unmatched": 0}
    turn.com_curve = spy
    try:
        for seed in range(games):
            state = game.new_game(("talos", "hyq"), seed)
            for _ in range(turns):
                calls.clear()
                state, rec = game.play_turn(state)
                if rec.get("outcome") == "fell":
                    break
                if "com_curve" not in rec:
                    continue
                info["moves"] += 1
                match = [
                    (a, kw, c) for a, kw, c in calls if c is not None and _same_curve(c, rec["com_curve"])
                ]
                if not match:
                    info["unmatched"] += 1
                    continue
                args, kwargs, curve = match[-1]
                problems.append(
                    {
                        "source": "game",
                        "seed": seed,
                        "turn": rec["turn"],
                        "character": rec["character"],
                        "args": args,
                        "kwargs": kwargs,
                        "curve": curve,
                    }
                )
    finally:
        turn.com_curve = original
    return problems, info


def _unpack(p: dict):
    """(character, phases, c0, K, goals, timing law) of a game problem's com_curve call."""
    a = p["args"]
    names = ("ch", "phases", "c0", "K", "goals", "timing_law", "effector", "q_now", "cost")
    bound = dict(zip(names, a))
    bound.update(p["kwargs"])
    return bound


def step_problem(phases, K, c0, goal, mass: float, character: str, source: str = "random") -> dict:
    """A one-step problem given directly: our 2PAC curve is planned here (None on failure)."""

    goals = [None] * (len(phases) - 1) + [goal]
    try:
        curve = plan(phases, c0, K, mass, mode="2pac", goals=goals)
    except (ValueError, AssertionError):
        curve = None
    return {
        "source": source,
        "character": character,
        "phases": tuple(phases),
        "K": list(K),
        "c0": np.asarray(c0, float),
        "goal": np.asarray(goal, float),
        "mass": float(mass),
        "curve": curve,
    }


def random_problems(steps: int = RANDOM_STEPS, seed: int = 3) -> list[dict]:
    """Random Twister-like steps of section `transition`'s Player, per character."""

    out = []
    for name in CHARACTERS:
        player = Player(name, np.random.default_rng(seed))
        for _ in range(steps):
            phases, K, start, goal, _ = player.move()
            out.append(step_problem(phases, K, start, goal, player.mass, name))
    return out


def _prepare(p: dict) -> None:
    """Fill in the problem's common fields and our timed solver."""

    if p["source"] == "game":
        b = _unpack(p)
        ch = b["ch"]
        p.update(
            phases=tuple(b["phases"]),
            K=list(b["K"]),
            c0=np.asarray(b["c0"], float),
            goal=np.asarray(b["goals"][-1], float),
            mass=ch.mass,
        )
        args, kwargs = p["args"], p["kwargs"]
        phases = tuple(b["phases"])
        creation = len(phases) == 2 and len(phases[1]) > len(phases[0])
        margin = 0.0 if creation else turn.com_margin(ch)

        def ours_plan():
            # com_curve's first and usual call: transition points (QP (13)) + 2PAC curve
            return plan(
                phases,
                b["c0"],
                b["K"],
                ch.mass,
                mode="2pac",
                goals=b["goals"],
                timing=b["timing_law"],
                com_margin=margin,
                strict=True,
                cost=b.get("cost"),
            )

        def ours_com_curve():
            return turn.com_curve(*args, **kwargs)[0]

        p["detour"] = p["curve"].mode != "2pac"
        ours = ours_com_curve if p["detour"] else ours_plan
        p["ours_com_curve"] = ours_com_curve
    else:

        def ours():
            goals = [None] * (len(p["phases"]) - 1) + [p["goal"]]
            return plan(p["phases"], p["c0"], p["K"], p["mass"], mode="2pac", goals=goals)

        p["detour"] = False
        p["ours_com_curve"] = None
    p["ours"] = ours


def _safe_time(fn) -> float | None:
    try:
        return median_time(fn, REPEAT, WARMUP)
    except (ValueError, AssertionError):
        return None


# ---------------------------------------------------------------------------
# the section


def measure(problems: list[dict], timing: bool = True) -> tuple[list[dict], str | None]:
    """Both solvers on every problem: times, success, sampled validity. Adds to each problem."""
    for p in problems:
        _prepare(p)
    cases = []
    for p in problems:
        curve = p["curve"]
        if curve is not None:
            durations = phase_durations(curve)
        else:  # ours failed: theirs gets the durations of the default timing law
            durations = np.full(len(p["phases"]), 1.0)
        p["durations"] = durations
        p["their_durations"] = their_durations(durations)
        p["times"] = sample_times(float(durations.sum()))
        cases.append(
            croc_case(p["phases"], p["K"], p["c0"], p["goal"], p["their_durations"], p["mass"], p["times"])
        )
    if timing:
        for p in problems:
            p["ours_time"] = _safe_time(p["ours"])
            p["ours_com_curve_time"] = _safe_time(p["ours_com_curve"]) if p["ours_com_curve"] else None
    base, why = run_croc(cases, timing=timing)
    if base is None:
        return problems, why
    for p, r in zip(problems, base):
        p["theirs"] = r
        curve = p["curve"]
        if curve is not None:
            t = p["times"]
            p["ours_valid"] = sample_validity(
                p["phases"], p["durations"], t, curve.position(t), curve.acceleration(t), p["mass"]
            )
        if r.get("success"):
            p["theirs_valid"] = sample_validity(
                p["phases"],
                p["their_durations"],
                p["times"],
                np.array(r["com"]),
                np.array(r["acc"]),
                p["mass"],
            )
    return problems, None


def _figures(problems: list[dict], label: str, extra: dict):
    solved = [p for p in problems if p["curve"] is not None and p["theirs"].get("success")]
    timed = [p for p in solved if p.get("ours_time") and p["theirs"].get("time")]
    n = len(problems)
    suffix = "" if label == "all" else f".{label}"
    base = "hpp-bezier-com-traj computeCOMTraj"
    common = dict(problems=n, **extra)
    if timed:
        ratios = [p["ours_time"] / p["theirs"]["time"] for p in timed]
        ours_ms = 1e3 * statistics.median(p["ours_time"] for p in timed)
        theirs_ms = 1e3 * statistics.median(p["theirs"]["time"] for p in timed)
        cc_ms = [p["ours_com_curve_time"] for p in timed if p.get("ours_com_curve_time")]
        two = [p["ours_time"] for p in timed if not p["detour"]]
        direct = [r for r, p in zip(ratios, timed) if not p["detour"]]
        yield figure(
            f"transition.croc.time_ratio{suffix}",
            round(statistics.median(ratios), 4),
            "ours/theirs",
            target="<= 0.1",
            timed=len(timed),
            ratio_2pac_only=round(statistics.median(direct), 4) if direct else None,
            ratio_p10=round(float(np.percentile(ratios, 10)), 4),
            ratio_p90=round(float(np.percentile(ratios, 90)), 4),
            **common,
        )
        yield figure(
            f"transition.croc.ours_ms{suffix}",
            round(ours_ms, 3),
            "ms",
            baseline=base,
            baseline_value=round(theirs_ms, 3),
            ours_com_curve_ms=round(1e3 * statistics.median(cc_ms), 3) if cc_ms else None,
            detours=sum(bool(p["detour"]) for p in timed),
            ours_2pac_only_ms=(round(1e3 * statistics.median(two), 3) if two else None),
            timed=len(timed),
            **common,
        )
        solve_ms = 1e3 * statistics.median(p["theirs"]["solve_time"] for p in timed)
        yield figure(
            f"transition.croc.theirs_ms{suffix}",
            round(theirs_ms, 3),
            "ms",
            theirs_solve_ms=round(solve_ms, 3),
            timed=len(timed),
            **common,
        )
    if n:
        ours_ok = sum(p["curve"] is not None for p in problems)
        theirs_ok = sum(bool(p["theirs"].get("success")) for p in problems)
        yield figure(
            f"transition.croc.success{suffix}",
            round(100.0 * ours_ok / n, 2),
            "%",
            baseline=base,
            baseline_value=round(100.0 * theirs_ok / n, 2),
            ours=ours_ok,
            theirs=theirs_ok,
            **common,
        )
    if solved:
        ov = np.concatenate([p["ours_valid"] for p in solved])
        tv = np.concatenate([p["theirs_valid"] for p in solved])
        yield figure(
            f"transition.croc.validity{suffix}",
            round(100.0 * float(ov.mean()), 2),
            "% samples",
            baseline=base,
            baseline_value=round(100.0 * float(tv.mean()), 2),
            ours_curves_fully_valid=sum(bool(p["ours_valid"].all()) for p in solved),
            theirs_curves_fully_valid=sum(bool(p["theirs_valid"].all()) for p in solved),
            curves=len(solved),
            samples_per_curve=SAMPLES,
            checker="planner.bench.physics.force_residual",
            **common,
        )


def run():
    games, info = game_problems()
    rand = random_problems()
    problems = games + rand
    problems, why = measure(problems)
    if why is not None:
        yield figure("transition.croc.time_ratio", float("nan"), "ours/theirs", baseline_skipped=why)
        return
    groups = {"all": problems}
    for src in ("game", "random"):
        groups[src] = [p for p in problems if p["source"] == src]
        for name in CHARACTERS:
            groups[f"{src}.{name}"] = [p for p in problems if p["source"] == src and p["character"] == name]
    for name in CHARACTERS:
        groups[name] = [p for p in problems if p["character"] == name]
    for label, group in groups.items():
        extra = (
            {"game_moves_played": info["moves"], "game_moves_unmatched": info["unmatched"]}
            if label.startswith("game") or label == "all"
            else {}
        )
        yield from _figures(group, label, extra)
