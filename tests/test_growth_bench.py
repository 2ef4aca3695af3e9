"""The growth bench's helpers (planner.bench.growth): the log-log exponent and the pair
counter wrapped around CollisionScene.query."""
from __future__ import annotations

import numpy as np
import pytest

from planner.bench.growth import PairCounter, growth_exponent


def test_exponent_of_power_laws():
    n = np.array([1.0, 2.0, 4.0, 8.0])
    assert growth_exponent(n, 3.0 * n) == pytest.approx(1.0)
    assert growth_exponent(n, 0.5 * n ** 2) == pytest.approx(2.0)
    assert growth_exponent(n, np.full(4, 7.0)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError):
        growth_exponent([2.0, 2.0], [1.0, 3.0])


def _tiny_scene(x: float):
    """Talos against one 10 cm cube (no mat, no other player) at x m in front of its base."""
    import coal
    import pinocchio as pin

    from planner.characters import load_character
    from planner.wholebody.collision import CollisionScene, Obstacle

    ch = load_character("talos")
    cube = Obstacle("cube", coal.Box(0.1, 0.1, 0.1), pin.SE3(np.eye(3), np.array([x, 0.0, 1.0])))
    scene = CollisionScene("talos", [cube])
    ws = scene.workspace()
    scene.update(ws, ch.q_ref)
    return scene, ws


def test_pair_counter_counts_the_evaluated_pairs():
    from planner.wholebody import collision

    scene, ws = _tiny_scene(3.0)
    original = collision.CollisionScene._fixed_pair
    with PairCounter() as counter:
        # without the minimum search a cube far away costs no exact distance at all
        scene.query(ws, 0.03, kinds=(collision.OBSTACLE,), minimum=False)
        assert (counter.queries, counter.evaluated, counter.fixed) == (1, 0, {})
        # with it, the cube's pairs are evaluated until their bound passes the best distance:
        # every one counted once, under its kind
        r = scene.query(ws, 0.03, kinds=(collision.OBSTACLE,), minimum=True)
        assert counter.queries == 2
        assert counter.evaluated == counter.fixed[collision.OBSTACLE] >= 1
        assert counter.near == {}
        assert np.isfinite(r.minimum[collision.OBSTACLE])
    # the wrappers are gone afterwards
    assert collision.CollisionScene._fixed_pair is original
    scene.query(ws, 0.03, kinds=(collision.OBSTACLE,), minimum=True)
    assert counter.queries == 2


def test_pair_counter_counts_self_pairs():
    from planner.wholebody import collision

    scene, ws = _tiny_scene(3.0)
    with PairCounter() as counter:
        scene.query(ws, 0.03, kinds=(collision.SELF,), minimum=True)
        # self pairs go through the distance calls, not the fixed-body pairs
        assert counter.queries == 1 and counter.evaluated >= 1 and counter.fixed == {}
        # a second query from the same workspace: the bounds of the first prune every pair
        before = counter.evaluated
        scene.query(ws, 0.03, kinds=(collision.SELF,), minimum=False)
        assert counter.evaluated - before <= len(scene.pairs)


def test_pair_counter_counts_near_pairs():
    from planner.wholebody import collision

    scene, ws = _tiny_scene(3.0)
    with PairCounter() as counter:
        # a margin wider than the distance makes the cube's nearest pairs near ones
        r = scene.query(ws, 10.0, kinds=(collision.OBSTACLE,), minimum=False)
        assert counter.evaluated == counter.fixed[collision.OBSTACLE] == len(r.near) > 0
        assert counter.near == {collision.OBSTACLE: len(r.near)}


def test_pair_counter_counts_every_self_pair_on_both_distance_paths():
    from planner.characters import load_character
    from planner.wholebody import collision

    scene, ws = _tiny_scene(3.0)
    with PairCounter() as counter:
        # a 10 m margin: every self pair is near, so every one is evaluated, once
        r = scene.query(ws, 10.0, kinds=(collision.SELF,), minimum=False)
        assert counter.evaluated == len(r.near) == len(scene.pairs) > 0
        # a second update gives the workspace Pinocchio's geometry data: the same pairs go
        # through pinocchio.computeDistance instead, and are counted the same
        scene.update(ws, load_character("talos").q_ref)
        assert ws.geometry_data is not None
        r = scene.query(ws, 10.0, kinds=(collision.SELF,), minimum=False)
        assert counter.evaluated == 2 * len(scene.pairs) and len(r.near) == len(scene.pairs)
        assert counter.near == {collision.SELF: 2 * len(scene.pairs)}


def test_scaled_curve_is_the_same_path_slower():
    from planner.bench.growth import _step_problem, scaled_curve
    from planner.centroidal import trajectory

    phases, K, start, goal = _step_problem(3, 90.0)
    curve = trajectory.plan(phases, start, K, 90.0, mode="2pac", goals=[None, None, goal])
    slow = scaled_curve(curve, 2.0)
    assert slow.duration == pytest.approx(2.0 * curve.duration)
    assert np.allclose(slow.switch_times, 2.0 * np.asarray(curve.switch_times))
    t = np.linspace(0.0, curve.duration, 7)
    assert np.allclose(slow.position(2.0 * t), curve.position(t))
    assert np.allclose(slow.velocity(2.0 * t), 0.5 * curve.velocity(t))


def test_the_growth_bench_captures_the_games_own_motion_requests():
    """capture_moves observes planner.wholebody.motion.generate_motion as the turn calls it:
    the captured motion is the one the game played (same frames)."""
    from planner.bench.growth import capture_moves

    found = capture_moves(characters=("talos",), seeds=(0,), max_turns=4)
    assert "talos" in found, "no Talos move captured from the game's motion requests"
    request, motion, state, seed, turn = found["talos"]
    assert motion.ok and request.character == "talos" and seed == 0
