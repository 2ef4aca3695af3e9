"""The croc bench (planner.bench.croc): our 2PAC curve and hpp-bezier-com-traj's
computeCOMTraj on the same small one-step problem, and the one checker both are judged by."""
from __future__ import annotations

import numpy as np
import pytest

from planner.bench import croc
from planner.centroidal.contacts import Phase, surface_contact
from planner.centroidal.polytopes import Polytope

pytestmark = pytest.mark.skipif(croc.croc_environment() is None,
                                reason="hpp-bezier-com-traj is not installed (no cmeel.prefix/lib with it)")

MASS = 90.0
TOL = 1e-6


def _box(lo, hi) -> Polytope:
    return Polytope(np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -np.asarray(lo, float)]))


def _foot(name, x, y):
    return surface_contact(name, np.eye(3), [x, y, 0.0], 0.1, 0.05, 0.6)


def _step():
    """Two feet, the right one lifted, put down 20 cm ahead: a biped's step."""
    both = Phase((_foot("l", 0.0, 0.1), _foot("r", 0.0, -0.1)))
    left = both.without("r")
    after = left.with_contact(_foot("r", 0.2, -0.1))
    K = [_box([-0.5, -0.5, 0.7], [0.6, 0.5, 0.95])] * 3
    return croc.step_problem([both, left, after], K, [0.0, 0.0, 0.85], [0.1, 0.0, 0.85], MASS, "biped")


@pytest.fixture(scope="module")
def solved():
    problems, why = croc.measure([_step()], timing=False)
    assert why is None, why
    return problems[0]


def test_both_solve_from_rest_to_rest(solved):
    p = solved
    curve, theirs = p["curve"], p["theirs"]
    assert curve is not None and theirs.get("success"), theirs.get("error")
    T = curve.duration
    assert np.allclose(curve.position(0.0), p["c0"], atol=TOL)
    assert np.allclose(curve.position(T), p["goal"], atol=TOL)
    for t in (0.0, T):
        assert np.linalg.norm(curve.velocity(t)) < TOL and np.linalg.norm(curve.acceleration(t)) < TOL
    # theirs over the same phase durations, sampled at the same times (both ends included)
    assert theirs["duration"] == pytest.approx(T, abs=1e-9)
    com = np.array(theirs["com"])
    assert np.allclose(com[0], p["c0"], atol=TOL) and np.allclose(com[-1], p["goal"], atol=TOL)
    assert np.abs(theirs["vel_ends"]).max() < TOL and np.abs(theirs["acc_ends"]).max() < TOL
    assert len(p["times"]) == croc.SAMPLES and p["times"][0] == 0.0 and p["times"][-1] == pytest.approx(T)


def test_checker_judges_both(solved):
    p = solved
    # theirs is valid at every sample of this easy step; ours (2PAC, non-strict swing)
    # leaves eq (1) during part of the swing, as planner.centroidal.validation finds too
    from planner.centroidal.validation import validate

    assert p["theirs_valid"].all()
    assert p["ours_valid"].mean() == pytest.approx(validate(p["curve"], MASS).ratio, abs=0.05)
    # at rest over the final stance's centre, valid
    rest = np.tile(p["goal"], (len(p["times"]), 1))
    assert croc.sample_validity(p["phases"], p["durations"], p["times"], rest, 0.0 * rest, MASS)[-10:].all()
    # the same checker rejects the COM path pushed 1 m sideways, out of every support
    for coms, accs in ((p["curve"].position(p["times"]), p["curve"].acceleration(p["times"])),
                       (np.array(p["theirs"]["com"]), np.array(p["theirs"]["acc"]))):
        pushed = coms + np.array([0.0, 1.0, 0.0])
        assert not croc.sample_validity(p["phases"], p["durations"], p["times"], pushed, accs, MASS).any()


def test_active_phase_switch_belongs_to_next():
    assert croc.active_phase([1.0, 0.5, 1.0], [0.0, 0.99, 1.0, 1.49, 1.5, 2.5]).tolist() == [0, 0, 1, 1, 2, 2]


def test_zero_duration_phase_gets_the_shortest_timing():
    d = croc.their_durations([0.0, 0.5, 1.0])
    assert d.tolist() == pytest.approx([croc.MIN_PHASE, 0.5, 1.0 - croc.MIN_PHASE])
    assert croc.their_durations([0.4, 0.5]).tolist() == [0.4, 0.5]


def test_a_recorded_curve_matches_only_the_curve_with_the_same_pieces():
    from planner.centroidal.bezier import Bezier

    class Curve:
        def __init__(self, pieces):
            self.pieces = pieces

    cubic = Bezier(np.arange(12, dtype=float).reshape(4, 3), 0.5)
    quartic = Bezier(np.arange(15, dtype=float).reshape(5, 3), 0.5)
    record = {"pieces": [{"control_points": cubic.points.tolist(), "duration": 0.5}]}
    assert croc._same_curve(Curve([cubic]), record)
    # a piece of another degree is another curve, not an error
    assert not croc._same_curve(Curve([quartic]), record)
    assert not croc._same_curve(Curve([cubic, cubic]), record)
