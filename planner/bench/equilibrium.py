"""Bench section `equilibrium`: support regions and point checks for 1..6 contacts.

Baseline: the authors' C++ library hpp-centroidal-dynamics (double description for the
region, its dual LP for the check).  It loads only with LD_LIBRARY_PATH pointing at its
cmeel prefix when the process starts, and `planner/` must not import it, so it runs in a
child process (`run_hpp`) that times itself; nothing of it enters this process.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from planner.bench import cmeel_environment, figure, run_child
from planner.centroidal import equilibrium as eq
from planner.centroidal.contacts import Phase, surface_contact
from planner.solvers import solve_lp

MASS = 90.0
FOOT_HALF = (0.1, 0.05)  # Talos-sized sole, 4 corners per contact
REGION_CASES = {1: 300, 2: 300, 3: 200, 4: 200, 5: 150, 6: 150}
BASELINE_REGION_CASES = {1: 200, 2: 150, 3: 100, 4: 80, 5: 40, 6: 30}
CHECK_CASES, CHECK_POINTS = 30, 20


# ---------------------------------------------------------------------------
# random phases, generated so the C++ library sees exactly the same friction pyramids


def hpp_aligned_rotation(normal) -> np.ndarray:
    """Contact rotation whose 4 friction rays coincide with hpp-centroidal-dynamics' rays.

    The library builds tangents T1 = N x y (or N x x), T2 = N x T1 and puts its rays at 45
    degrees between them; ours lie along the frame's x and y axes, hence the 45-degree turn.
    """
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    t1 = np.cross(n, [0.0, 1.0, 0.0])
    if np.linalg.norm(t1) < 1e-5:
        t1 = np.cross(n, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    t2 /= np.linalg.norm(t2)
    ex = (t1 + t2) / np.sqrt(2.0)
    ey = np.cross(n, ex)
    return np.column_stack([ex, ey, n])


def random_normal(rng, max_tilt_deg: float) -> np.ndarray:
    tilt = np.deg2rad(rng.uniform(0.0, max_tilt_deg))
    yaw = rng.uniform(0.0, 2.0 * np.pi)
    return np.array([np.sin(tilt) * np.cos(yaw), np.sin(tilt) * np.sin(yaw), np.cos(tilt)])


def random_phase(
    rng, n_contacts: int, max_tilt_deg: float = 40.0, friction=None, spread: float = 1.0
) -> Phase:
    """n non-coplanar surface contacts within a ~1 m box, one friction coefficient."""
    mu = rng.uniform(0.5, 1.0) if friction is None else friction
    contacts = []
    for i in range(n_contacts):
        R = hpp_aligned_rotation(random_normal(rng, max_tilt_deg))
        pos = rng.uniform([-spread / 2, -spread / 2, 0.0], [spread / 2, spread / 2, 0.5 * spread])
        contacts.append(surface_contact(f"e{i}", R, pos, *FOOT_HALF, mu))
    return Phase(tuple(contacts))


def hpp_case(phase: Phase) -> dict:
    """The phase in the library's input format (points, per-point normals, one mu)."""
    normals = np.vstack([np.tile(c.normal, (len(c.local_points), 1)) for c in phase.contacts])
    return {"points": phase.points().tolist(), "normals": normals.tolist(), "mu": phase.contacts[0].friction}


# ---------------------------------------------------------------------------
# the C++ library in a child process

_WORKER = r"""
import json, os, sys, time, statistics
# The library prints debug lines on stdout: keep fd 1 for them (sent to stderr) and
# answer on a duplicate of the original stdout.
answer = os.fdopen(os.dup(1), "w")
os.dup2(2, 1)
import numpy as np
import hpp_centroidal_dynamics as h

req = json.load(sys.stdin)
mass = req["mass"]
PP = h.EquilibriumAlgorithm.EQUILIBRIUM_ALGORITHM_PP
DLP = h.EquilibriumAlgorithm.EQUILIBRIUM_ALGORITHM_DLP
LP = h.EquilibriumAlgorithm.EQUILIBRIUM_ALGORITHM_LP
out = []
for case in req["cases"]:
    P = np.array(case["points"], float); N = np.array(case["normals"], float); mu = case["mu"]
    res = {}
    if "region_time" in req["want"]:
        e = h.Equilibrium("bench", mass, 4, h.SolverLP.SOLVER_LP_QPOASES, False, 10, False)
        t0 = time.perf_counter()
        ok = e.setNewContacts(P, N, mu, PP)
        res["region_time"] = time.perf_counter() - t0
        res["region_ok"] = bool(ok)
    coms = [np.array(c, float) for c in case.get("coms", [])]
    if "check_time" in req["want"]:
        e = h.Equilibrium("bench", mass, 4, h.SolverLP.SOLVER_LP_QPOASES, False, 10, False)
        e.setNewContacts(P, N, mu, DLP)
        for c in coms[:3]:
            e.computeEquilibriumRobustness(c)
        ts = []
        for c in coms:
            t0 = time.perf_counter()
            e.computeEquilibriumRobustness(c)
            ts.append(time.perf_counter() - t0)
        res["check_times"] = ts
    if "classify" in req["want"]:
        e = h.Equilibrium("oracle", mass, 4, h.SolverLP.SOLVER_LP_QPOASES, False, 10, False)
        ok = e.setNewContacts(P, N, mu, PP)
        res["region_ok"] = bool(ok)
        res["inside"] = [bool(e.checkRobustEquilibrium(c)[1]) for c in coms] if ok else None
    if "robustness" in req["want"]:
        e = h.Equilibrium("oracle", mass, 4, h.SolverLP.SOLVER_LP_QPOASES, False, 10, False)
        e.setNewContacts(P, N, mu, LP)
        rob = []
        for c in coms:
            status, r = e.computeEquilibriumRobustness(c)
            rob.append([str(status).rsplit(".", 1)[-1], float(r)])
        res["robustness"] = rob
    out.append(res)
json.dump(out, answer)
answer.close()
"""


def hpp_environment() -> dict | None:
    """Environment letting a child process load hpp_centroidal_dynamics, or None."""
    return cmeel_environment("libhpp-centroidal-dynamics")


def run_hpp(cases: list[dict], want: list[str], mass: float = MASS, timeout: float = 600.0):
    """Run the C++ library on `cases`; returns (results, None) or (None, reason)."""
    env = hpp_environment()
    if env is None:
        return None, "hpp-centroidal-dynamics is not installed (no cmeel.prefix/lib with it)"
    payload = {"mass": mass, "want": want, "cases": cases}
    return run_child(_WORKER, payload, env, "hpp-centroidal-dynamics", timeout)


# ---------------------------------------------------------------------------
# the section


def _time_regions(phases) -> list[float]:
    eq.support_region(random_phase(np.random.default_rng(99), 3), MASS)  # warm imports
    times = []
    for ph in phases:
        t0 = time.perf_counter()
        eq.support_region(ph, MASS)
        times.append(time.perf_counter() - t0)
    return times


def _check_points(rng, phase: Phase, k: int) -> np.ndarray:
    """COMs around the contacts, about half of them statically feasible."""
    pts = phase.points()
    lo, hi = pts[:, :2].min(axis=0) - 0.1, pts[:, :2].max(axis=0) + 0.1
    xy = rng.uniform(lo, hi, size=(k, 2))
    return np.column_stack([xy, np.full(k, pts[:, 2].max() + 0.8)])


def _time_checks(phases, coms) -> list[float]:
    times = []
    for ph, cs in zip(phases, coms):
        eq.static_margin(ph, cs[0], MASS)  # builds the phase's generators once
        for c in cs:
            t0 = time.perf_counter()
            eq.static_margin(ph, c, MASS)
            times.append(time.perf_counter() - t0)
    return times


def _solver_choice(rng):
    """The measurements behind the solver choices, on 4-contact phases.

    Point check: the 6-variable dual LP on daqp against the (4n+1)-variable primal and
    against proxsuite.  Region: one extreme-point LP per direction (what an iterative
    polygon expansion needs ~2 x vertices of) against our whole shadow-vertex walk.
    """

    phases = [random_phase(rng, 4) for _ in range(8)]
    check = {"daqp_dual": [], "proxsuite_dual": [], "daqp_primal": []}
    direction = {"daqp": [], "proxsuite": []}
    for ph in phases:
        data = eq._phase_data(ph)
        for c in _check_points(rng, ph, 8):
            w = eq.gravito_inertial_wrench(c, np.zeros(3), MASS)
            for name, backend in (("daqp_dual", "daqp"), ("proxsuite_dual", "proxsuite")):
                t0 = time.perf_counter()
                solve_lp(
                    w,
                    C=data.dual_C,
                    u=data.dual_u,
                    E=data.dual_E,
                    b=np.ones(1),
                    regularisation=0.0,
                    backend=backend,
                )
                check[name].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            eq._primal_margin(data, w)
            check["daqp_primal"].append(time.perf_counter() - t0)
        A, b, P, _ = eq._projection_problem(ph, 0.0)
        for ang in np.linspace(0.0, 2 * np.pi, 6, endpoint=False):
            d = np.array([np.cos(ang), np.sin(ang)])
            for backend in direction:
                t0 = time.perf_counter()
                solve_lp(
                    -(d @ P),
                    E=A,
                    b=b,
                    lb=np.zeros(A.shape[1]),
                    regularisation=0.0,
                    backend=backend,
                    max_iter=10000,
                )
                direction[backend].append(time.perf_counter() - t0)
    for name, ts in check.items():
        yield figure(f"equilibrium.solver.check4.{name}", 1e6 * statistics.median(ts), "us")
    for name, ts in direction.items():
        yield figure(f"equilibrium.solver.direction_lp4.{name}", 1e6 * statistics.median(ts), "us")


def run():
    rng = np.random.default_rng(2018)
    baseline = "hpp-centroidal-dynamics"
    for n in range(1, 7):
        phases = [random_phase(rng, n) for _ in range(REGION_CASES[n])]
        ours = _time_regions(phases)
        regions = [eq.support_region(ph, MASS) for ph in phases]
        base, why = run_hpp([hpp_case(ph) for ph in phases[: BASELINE_REGION_CASES[n]]], ["region_time"])
        extra = {
            "cases": len(phases),
            "median_vertices": float(np.median([len(r.vertices) for r in regions])),
            "empty_fraction": float(np.mean([r.empty for r in regions])),
        }
        if base is None:
            yield figure(
                f"equilibrium.region.{n}", 1e3 * statistics.median(ours), "ms", baseline_skipped=why, **extra
            )
        else:
            theirs = [r["region_time"] for r in base]
            yield figure(
                f"equilibrium.region.{n}",
                1e3 * statistics.median(ours),
                "ms",
                baseline=f"{baseline} (double description)",
                baseline_value=1e3 * statistics.median(theirs),
                baseline_cases=len(theirs),
                **extra,
            )

        check_phases = phases[:CHECK_CASES]
        coms = [_check_points(rng, ph, CHECK_POINTS) for ph in check_phases]
        ours = _time_checks(check_phases, coms)
        cases = [dict(hpp_case(ph), coms=cs.tolist()) for ph, cs in zip(check_phases, coms)]
        base, why = run_hpp(cases, ["check_time"])
        if base is None:
            yield figure(f"equilibrium.check.{n}", 1e6 * statistics.median(ours), "us", baseline_skipped=why)
        else:
            theirs = [t for r in base for t in r["check_times"]]
            yield figure(
                f"equilibrium.check.{n}",
                1e6 * statistics.median(ours),
                "us",
                baseline=f"{baseline} (dual LP, qpOASES)",
                baseline_value=1e6 * statistics.median(theirs),
            )

    yield from _solver_choice(rng)

    # Trajectory validation: many (com, acc) samples of one phase at once.
    phases = [random_phase(rng, 4) for _ in range(10)]
    per_sample = []
    for ph in phases:
        coms = _check_points(rng, ph, 200)
        accs = rng.normal(scale=1.0, size=(200, 3))
        eq.dynamic_margins(ph, coms[:2], accs[:2], MASS)
        t0 = time.perf_counter()
        eq.dynamic_margins(ph, coms, accs, MASS)
        per_sample.append((time.perf_counter() - t0) / len(coms))
    yield figure("equilibrium.validate.4", 1e6 * statistics.median(per_sample), "us/sample")
