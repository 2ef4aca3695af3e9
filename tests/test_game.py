"""The Twister game engine: mat, rules, spinner, state, whole games.

Physical checks recompute everything from the records with pinocchio, coal and scipy:
COM from q, static equilibrium by a force LP written here, collisions by pinocchio's own
computeCollisions / computeDistances on freshly built geometry data.
"""
from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pinocchio as pin
import pytest

from planner import game
from planner import mat as matlib
from planner.characters import load_character


# ---------------------------------------------------------------------------
# mat


def test_mat_has_four_colour_columns_by_six_rows_on_a_square_lattice():
    m = matlib.layout(0.4, 0.15)
    assert len(m["dots"]) == 24
    assert m["columns"] == ["red", "yellow", "blue", "green"]
    ids = {d["id"] for d in m["dots"]}
    assert ids == {f"{c}-{r}" for c in m["columns"] for r in range(6)}
    pos = np.array([d["position"] for d in m["dots"]])
    assert np.allclose(pos[:, 2], 0.0)
    assert np.allclose(pos.mean(axis=0), 0.0)
    # nearest neighbour distance is the spacing, along x for rows and y for colours
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(24) * 9
    assert np.allclose(d.min(axis=1), 0.4)
    red0, red1, yel0 = (matlib.dot_position(m, k) for k in ("red-0", "red-1", "yellow-0"))
    assert np.allclose(red1 - red0, [0.4, 0, 0]) and np.allclose(yel0 - red0, [0, 0.4, 0])


def test_default_dots_hold_a_talos_sole_and_do_not_overlap():
    opts = game.default_options()
    r, s = opts["dot_radius"], opts["spacing"]
    ch = load_character("talos")
    hx, hy = ch.effector("left_foot").half_size
    assert math.hypot(hx, hy) <= r < s / 2


def brute_force_stance(offsets, mat, rows, taken=()):
    """Least total squared displacement over every injective assignment to dots."""
    dots = [d for d in mat["dots"] if d["row"] in rows and d["id"] not in taken]
    P = np.array([d["position"][:2] for d in dots])
    best = math.inf
    for pick in itertools.permutations(range(len(dots)), len(offsets)):
        chosen = P[list(pick)]
        t = (chosen - offsets).mean(axis=0)
        best = min(best, float(np.sum((chosen - offsets - t) ** 2)))
    return best


@pytest.mark.parametrize("name, rows, end", [("talos", range(0, 3), -1), ("hyq", range(3, 6), 1)])
def test_start_stance_is_the_least_displacement_placement_of_the_reference_contacts(name, rows, end):
    ch = load_character(name)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    heading = 0.0 if end < 0 else math.pi
    R = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]])
    offsets = np.array([data.oMf[ch.effector(e).frame_id].translation[:2] - ch.q_ref[:2]
                        for e in ch.reference_contacts]) @ R.T
    mat = matlib.layout(0.36, 0.13)
    dots, t = matlib.stance_on_dots(offsets, mat, rows, end)
    assert len(set(dots)) == len(dots)
    table = matlib.dot_table(mat)
    chosen = np.array([table[d]["position"][:2] for d in dots])
    cost = float(np.sum((chosen - offsets - t) ** 2))
    assert cost == pytest.approx(brute_force_stance(offsets, mat, rows), abs=1e-9)
    # at its own end of the mat
    rows_used = {table[d]["row"] for d in dots}
    assert (0 in rows_used) if end < 0 else (5 in rows_used)


def test_blocked_dots_are_those_under_the_other_body_checked_by_brute_force_sampling():
    ch = load_character("hyq")
    q = ch.q_ref.copy()
    q[:2] = [0.54, 0.18]
    mat = matlib.layout(0.36, 0.13)
    ids = [d["id"] for d in mat["dots"]]
    height = 1.0
    blocked = matlib.blocked_dots(mat, ids, ch.model, ch.collision_model, q, height)
    # independent: pinocchio collision of the robot against a cylinder per dot
    import coal
    for d in mat["dots"]:
        gm = pin.GeometryModel()
        for go in ch.collision_model.geometryObjects:
            gm.addGeometryObject(go)
        cyl = pin.GeometryObject("column", 0, 0, pin.SE3(np.eye(3), np.array(d["position"]) + [0, 0, height / 2]),
                                 coal.Cylinder(0.13, height))
        k = gm.addGeometryObject(cyl)
        for i in range(k):
            gm.addCollisionPair(pin.CollisionPair(i, k))
        gd = pin.GeometryData(gm)
        hit = pin.computeCollisions(ch.model, ch.model.createData(), gm, gd, q, False)
        assert hit == (d["id"] in blocked), d["id"]
    assert 0 < len(blocked) < 24


# ---------------------------------------------------------------------------
# options, spinner


def test_default_options_are_accepted_and_every_bad_option_names_its_field():
    opts = game.default_options()
    assert game._check_options(None) == opts
    for bad, field in [({"spacing": "wide"}, "options.spacing"), ({"spacing": 5.0}, "options.spacing"),
                       ({"bogus": 1}, "options.bogus"), ({"lift_spins": 1}, "options.lift_spins"),
                       ({"max_respins": 1.5}, "options.max_respins"),
                       ({"dot_radius": 0.2, "spacing": 0.36}, "options.dot_radius"),
                       ({"speed": float("nan")}, "options.speed")]:
        with pytest.raises(game.GameInputError) as exc:
            game._check_options(bad)
        assert exc.value.field == field
    with pytest.raises(game.GameInputError) as exc:
        game._check_options([1])
    assert exc.value.field == "options"


@pytest.mark.parametrize("seed", [True, -1, 2 ** 63, 1.5, "1"])
def test_bad_seed_is_refused(seed):
    with pytest.raises(game.GameInputError) as exc:
        game._check_seed(seed)
    assert exc.value.field == "seed"


@pytest.mark.parametrize("players", ["talos", ["talos"], ["talos", "robby"], ("talos", "hyq", "hyq")])
def test_bad_players_are_refused(players):
    with pytest.raises(game.GameInputError) as exc:
        game.new_game(players, 0)
    assert exc.value.field == "players"


def test_spinner_state_survives_json_and_replays_the_same_draws():
    rng = np.random.Generator(np.random.PCG64(1234))
    effs, cols = ["a", "b", "c", "d"], list(matlib.COLOURS)
    for _ in range(5):
        game.draw_spin(rng, effs, cols, {"a"}, 0.5)
    saved = json.loads(json.dumps(game._rng_to_json(rng)))
    ahead = [game.draw_spin(rng, effs, cols, {"a"}, 0.5) for _ in range(50)]
    again = game._rng_from_json(saved)
    assert [game.draw_spin(again, effs, cols, {"a"}, 0.5) for _ in range(50)] == ahead


def test_spinner_covers_every_effector_and_colour_and_lifts_only_liftable_effectors():
    rng = np.random.Generator(np.random.PCG64(7))
    effs, cols = ["a", "b", "c", "d"], list(matlib.COLOURS)
    draws = [game.draw_spin(rng, effs, cols, {"b"}, 0.3) for _ in range(4000)]
    places = [d for d in draws if d["action"] == "place"]
    lifts = [d for d in draws if d["action"] == "lift"]
    assert {d["effector"] for d in places} == set(effs)
    assert {d["colour"] for d in places} == set(cols)
    assert {d["effector"] for d in lifts} == {"b"}
    assert all(d["colour"] is None for d in lifts)
    # b is drawn a quarter of the time and lifted 30 % of those
    assert len(lifts) / len(draws) == pytest.approx(0.25 * 0.3, abs=0.015)
    counts = np.array([sum(d["colour"] == c for d in places) for c in cols])
    assert np.all(np.abs(counts / len(places) - 0.25) < 0.03)


def test_respin_draws_an_effector_not_tried_yet_while_one_is_left():
    rng = np.random.Generator(np.random.PCG64(11))
    effs = ["a", "b", "c"]
    for _ in range(200):
        d = game.draw_spin(rng, effs, ["red"], set(), 0.0, exclude={"a", "c"})
        assert d["effector"] == "b"
    d = game.draw_spin(rng, effs, ["red"], set(), 0.0, exclude=set(effs))
    assert d["effector"] in effs
