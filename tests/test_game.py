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

from planner.centroidal.kinematics import effector_contact
from planner.characters import load_character
from planner.game import engine as game, mat as matlib
from planner.wholebody.settings import COM_HEIGHT_TOLERANCE, COM_TOLERANCE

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


@pytest.mark.parametrize("name, rows, end", [("talos", range(3), -1), ("hyq", range(3, 6), 1)])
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
        at = pin.SE3(np.eye(3), np.array(d["position"]) + [0, 0, height / 2])
        cyl = pin.GeometryObject("column", 0, 0, at, coal.Cylinder(0.13, height))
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


def test_respin_never_redraws_a_failed_lift_and_lifts_an_effector_whose_colours_all_failed():
    rng = np.random.Generator(np.random.PCG64(13))
    effs, cols = ["a", "b"], ["red", "blue"]
    # a's lift failed: a is placed on its open colour, never lifted again
    failed = {("a", game.LIFT), ("a", "red")}
    for _ in range(300):
        d = game.draw_spin(rng, effs, cols, {"a", "b"}, 0.9, exclude={"b"}, exclude_pairs=failed)
        assert game.draw_key(d) == ("a", "blue")
    # b's colours all failed: its lift is what is left, whatever the lift probability
    failed = {("b", "red"), ("b", "blue"), ("a", "red"), ("a", "blue"), ("a", game.LIFT)}
    for _ in range(300):
        d = game.draw_spin(rng, effs, cols, {"b"}, 0.1, exclude_pairs=failed)
        assert game.draw_key(d) == ("b", game.LIFT)
    # ... unless lifts are off
    d = game.draw_spin(rng, effs, cols, {"b"}, 0.0, exclude_pairs=failed)
    assert d["action"] == "place"


def test_draws_consume_the_same_numbers_whatever_is_excluded():
    effs, cols = ["a", "b", "c"], list(matlib.COLOURS)
    failed = {("a", game.LIFT), ("a", "red"), ("b", "blue")}
    ra, rb = (np.random.Generator(np.random.PCG64(5)) for _ in range(2))
    for _ in range(20):
        game.draw_spin(ra, effs, cols, {"a", "b"}, 0.5)
        game.draw_spin(rb, effs, cols, {"a"}, 0.2, exclude={"a"}, exclude_pairs=failed)
    assert ra.bit_generator.state == rb.bit_generator.state


@pytest.mark.parametrize("seed", range(12))
def test_no_draw_is_drawn_twice_in_a_turn_lifts_included_when_every_draw_fails(seed, monkeypatch):
    """The turn's rules alone (the planner answers no to everything): with lifts on and more
    respins than there are draws, every (effector, colour-or-lift) is asked at most once, then
    the player falls."""
    from planner.game import turn

    st = game.new_game(("talos", "hyq"), seed, {"lift_spins": True, "lift_probability": 0.5,
                                                "max_respins": 20})
    asked = []

    def refuse(ctx, spin, dot=None, retries=True):
        asked.append(game.draw_key(spin))
        return turn.AttemptResult(False, "refused by the test", [])

    monkeypatch.setattr(turn, "attempt", refuse)
    liftable = turn.TurnContext.build(st, 0).liftable()
    assert liftable, "no effector of the start stance can be lifted: lifts were not exercised"
    st2, rec = game.play_turn(st)
    keys = [game.draw_key(a) for a in rec["attempts"]]
    assert keys == asked and len(keys) == len(set(keys)), keys
    assert rec["outcome"] == "fell" and st2["status"] == "finished"
    every = 4 * len(matlib.COLOURS) + len(liftable)
    assert len(keys) == min(every, 21)


def _two_pass_planner(answers: dict, calls: list):
    """A stand-in for turn.attempt: answers[(draw index, retries)] -> "ok" | "deferred" |
    "no"; draws are numbered in the order first asked, and every call is logged."""
    from planner.game import turn

    order = {}

    def attempt(ctx, spin, dot=None, retries=True):
        k = order.setdefault(game.draw_key(spin), len(order))
        calls.append((k, retries))
        answer = answers.get((k, retries), "no")
        if answer != "ok":
            return turn.AttemptResult(False, f"draw {k} {answer}", [], deferred=answer == "deferred")
        real = turn.TurnContext.build(ctx.state, ctx.me)
        record = {"dot": None, "motion": {"q": [ctx.player["q"]], "com": [ctx.player["com"]]}}
        return turn.AttemptResult(True, None, [], record, dict(real.player))
    return attempt


def test_a_spin_whose_motion_needs_remedies_is_replanned_with_them_only_when_every_draw_failed(monkeypatch):
    from planner.game import turn

    st = game.new_game(("talos", "hyq"), 3, {"max_respins": 4})
    # draw 1 could be remedied, draw 3 succeeds at once: the remedies are never tried
    calls = []
    monkeypatch.setattr(turn, "attempt", _two_pass_planner({(1, False): "deferred", (3, False): "ok"}, calls))
    _, rec = game.play_turn(st)
    assert calls == [(0, False), (1, False), (2, False), (3, False)]
    assert rec["outcome"] == "respun" and [a["result"] for a in rec["attempts"]][-1] == "moved"
    # every draw fails the first pass: the deferred ones are planned again, in the order
    # drawn, with the remedies; the first that succeeds is played and the rest are not asked
    calls = []
    monkeypatch.setattr(turn, "attempt", _two_pass_planner(
        {(1, False): "deferred", (2, False): "deferred", (4, False): "deferred", (2, True): "ok"}, calls))
    _, rec = game.play_turn(st)
    assert calls == [(k, False) for k in range(5)] + [(1, True), (2, True)]
    results = [a["result"] for a in rec["attempts"]]
    assert results == ["draw 0 no", "draw 1 no", "moved", "draw 3 no", "draw 4 deferred"]
    assert rec["outcome"] == "respun" and rec["spin"]["effector"] == rec["attempts"][2]["effector"]
    # the first draw rescued by its remedies is a move, not a respin
    calls = []
    monkeypatch.setattr(turn, "attempt", _two_pass_planner({(0, False): "deferred", (0, True): "ok"}, calls))
    _, rec = game.play_turn(st)
    assert calls == [(k, False) for k in range(5)] + [(0, True)]
    assert rec["outcome"] == "moved" and rec["respun_because"] is None
    # nothing to remedy: the player falls after the first pass alone
    calls = []
    monkeypatch.setattr(turn, "attempt", _two_pass_planner({}, calls))
    st2, rec = game.play_turn(st)
    assert calls == [(k, False) for k in range(5)] and rec["outcome"] == "fell"


def test_respin_never_redraws_an_effector_and_colour_that_failed_this_turn():
    rng = np.random.Generator(np.random.PCG64(12))
    effs, cols = ["a", "b"], ["red", "blue", "green"]
    failed = {("a", "red"), ("a", "blue"), ("a", "green"), ("b", "red")}
    seen = set()
    for _ in range(300):
        d = game.draw_spin(rng, effs, cols, set(), 0.0, exclude=set(effs), exclude_pairs=failed)
        seen.add((d["effector"], d["colour"]))
    # every effector tried: only b's untried colours are left, both drawn
    assert seen == {("b", "blue"), ("b", "green")}
    # with every pair failed, the spinner still answers (the turn then runs out of draws)
    every = {(e, c) for e in effs for c in cols}
    d = game.draw_spin(rng, effs, cols, set(), 0.0, exclude_pairs=every)
    assert (d["effector"], d["colour"]) in every


# ---------------------------------------------------------------------------
# whole games (need the full pipeline: IK, 2PAC, motion)

SEED = 3
TURNS = 20
TOUCH_ZONE = 0.03


def strip_timings(record):
    r = json.loads(json.dumps(record))
    r.pop("timings_ms", None)
    return r


@pytest.fixture(scope="module")
def played():
    state = game.new_game(("talos", "hyq"), SEED)
    states, records = [state], []
    for _ in range(TURNS):
        if state["status"] != "playing":
            break
        state, rec = game.play_turn(state)
        states.append(state)
        records.append(rec)
    return states, records


def curve_position(com_curve, t):
    """Evaluate the record's COM curve (Bezier pieces) at time t, independently."""
    from math import comb

    start = 0.0
    pieces = com_curve["pieces"]
    for k, p in enumerate(pieces):
        T = p["duration"]
        if t <= start + T + 1e-12 or k == len(pieces) - 1:
            u = min(max((t - start) / T, 0.0), 1.0)
            P = np.array(p["control_points"])
            n = len(P) - 1
            w = np.array([comb(n, i) * u ** i * (1 - u) ** (n - i) for i in range(n + 1)])
            return w @ P
        start += T
    raise AssertionError("unreachable")


def frame_collides(ch, q, contact_effectors, mat, other_name, other_q):
    from tests.test_contact_planner import independent_collisions

    # bodies touching within round-off (0.1 mm, the engine's tolerance) do not collide
    d = independent_collisions(ch, q, contact_effectors, mat, other_name, other_q)
    return d["self"] < -1e-4 or d["mat"] < -1e-4 or d["other"] < 0.0


def test_a_seeded_game_plays_to_its_cap_or_a_fall_and_every_move_passes_the_motion_checks(played):
    states, records = played
    # A fall is part of the game (pinned by test_a_player_without_a_feasible_move_falls_
    # and_loses); since moves must also balance on their own frames (issue 9) this seed
    # falls at turn 15 where it used to reach the cap: the game must still last.
    assert len(records) >= 12
    assert all(r["outcome"] in ("moved", "respun") for r in records[:-1])
    if records[-1]["outcome"] == "fell":
        assert states[-1]["status"] == "finished" and states[-1]["result"]
    else:
        assert len(records) == TURNS and states[-1]["status"] == "playing"
    moves = [(b, r) for b, r in zip(states, records) if r["outcome"] != "fell"]
    assert moves
    for before, rec in moves:
        me = rec["player"]
        ch = load_character(rec["character"])
        other = before["players"][1 - me]
        m = rec["motion"]
        times, Q, C = np.array(m["times"]), np.array(m["q"]), np.array(m["com"])
        assert len(times) >= 2 and Q.shape == (len(times), ch.model.nq)
        # The motion starts where the player stood: its first frame only re-projects that
        # pose onto the held contacts (the stance drift left by the previous move, < 1 mm)
        # and pushes a pair of its bodies that ended that move inside the IK damper's
        # safety distance back toward it: Talos's left gripper 3.0 mm from its thigh (3.5
        # mm kept) moved the body by 2.75e-3 rad at most over this game (from rest in one
        # 50 Hz frame, 7 rad/s^2, within the 40 of the motion).
        assert np.allclose(Q[0], before["players"][me]["q"], atol=5e-3)
        switch = np.array(rec["com_curve"]["switch_times"])
        phases = rec["phases"]
        data = ch.model.createData()
        # the curve and the contact schedule run on the curve's own clock (a motion slowed
        # down around a jolt says which curve time each frame was made for)
        clock = np.array(m.get("curve_times") or times)
        for k, (t, q) in enumerate(zip(clock, Q)):
            com = pin.centerOfMass(ch.model, data, q)
            assert np.allclose(com, C[k], atol=1e-6)
            # the COM follows its curve within the motion's tolerances (2 cm across, 5 cm
            # in height: balance itself is checked on the frames, tests/test_move_physics)
            gap = com - curve_position(rec["com_curve"], t)
            assert np.linalg.norm(gap[:2]) < COM_TOLERANCE, (rec["turn"], t)
            assert abs(gap[2]) < COM_HEIGHT_TOLERANCE, (rec["turn"], t)
            pin.framesForwardKinematics(ch.model, data, q)
            # contacts held through the frame: those of the phase active at t, but a contact
            # about to be created is only checked once it is (its own phase)
            j = int(np.searchsorted(switch, t, side="right"))
            # of those, the ones the record holds at this frame: a frame resampled between
            # the last one in the air and the first on the mat is still in the air
            active = [c for c in phases[min(j, len(phases) - 1)] if c["effector"] in m["contacts"][k]]
            for c in active:
                # the contact frame's origin, a foot sphere's lowest point
                p = effector_contact(ch, c["effector"], data).translation
                assert np.linalg.norm(p - c["translation"]) < 1e-3, (rec["turn"], t, c["effector"])
            if k % 2 == 0 or k == len(times) - 1:
                # the swinging limb may touch the mat right at lift-off and touch-down
                # (within 3 cm of it, the motion generator's touch zone)
                allowed = [c["effector"] for c in active]
                e = rec["spin"]["effector"]
                if effector_contact(ch, e, data).translation[2] < TOUCH_ZONE:
                    allowed.append(e)
                assert not frame_collides(ch, q, allowed, before["mat"],
                                          other["character"], other["q"]), (rec["turn"], t)
        v = rec["validation"]
        assert v["max_stance_drift"] < 1e-3 and not v["collisions"]
        assert 0.0 <= v["dynamic_validity"] <= 1.0


def test_no_hyq_foot_sphere_sinks_into_the_mat_in_the_seeded_game(played):
    from tests.test_rolling_feet import assert_foot_spheres_out_of_the_mat

    _, records = played
    moves = [r for r in records if r["character"] == "hyq" and r["outcome"] != "fell"]
    assert moves
    for rec in moves:
        assert_foot_spheres_out_of_the_mat(rec)


def test_same_seed_replays_the_same_game(played):
    states, records = played
    state = game.new_game(("talos", "hyq"), SEED)
    assert json.dumps(state, sort_keys=True) == json.dumps(states[0], sort_keys=True)
    for k in range(min(4, len(records))):
        state, rec = game.play_turn(json.loads(json.dumps(state)))   # through JSON, as the service stores it
        assert strip_timings(rec) == strip_timings(records[k])
        assert json.dumps(state, sort_keys=True) == json.dumps(states[k + 1], sort_keys=True)
    other = game.new_game(("talos", "hyq"), SEED + 1)
    _, rec = game.play_turn(other)
    assert strip_timings(rec)["spin"] != strip_timings(records[0])["spin"] or \
        strip_timings(rec)["motion"] != strip_timings(records[0])["motion"]


def test_no_two_effectors_ever_share_a_dot_and_contacts_sit_on_their_dots(played):
    states, _ = played
    for st in states:
        used = [d for p in st["players"] for d in p["contacts"].values() if d is not None]
        assert len(used) == len(set(used))
        for p in st["players"]:
            ch = load_character(p["character"])
            data = ch.model.createData()
            pin.framesForwardKinematics(ch.model, data, np.array(p["q"]))
            for e, d in p["contacts"].items():
                if d is None:
                    continue
                centre = matlib.dot_position(st["mat"], d)
                placed = np.array(p["placements"][e]["position"])
                M = data.oMf[ch.effector(e).frame_id]
                # the contact frame's origin, a foot sphere's lowest point
                assert np.linalg.norm(effector_contact(ch, e, data).translation - placed) < 1e-3
                # every contact point inside the dot's disc
                pts = ch.effector(e).contact_points(M)
                assert np.all(np.linalg.norm(pts[:, :2] - centre[:2], axis=1) <= st["mat"]["dot_radius"])
                assert np.all(np.abs(pts[:, 2]) < 1e-3)


def test_the_moving_limb_changes_dot_and_lands_on_the_drawn_colour(played):
    states, records = played
    for before, after, rec in zip(states, states[1:], records):
        if rec["outcome"] == "fell":
            continue
        me, spin = rec["player"], rec["spin"]
        e = spin["effector"]
        if spin["action"] == "place":
            assert rec["dot"].split("-")[0] == spin["colour"]
            assert after["players"][me]["contacts"][e] == rec["dot"] != before["players"][me]["contacts"][e]
        # the other player did not move
        assert after["players"][1 - me]["q"] == before["players"][1 - me]["q"]
        assert len(rec["attempts"]) <= 1 + before["options"]["max_respins"]


def test_chosen_dots_were_never_under_the_other_player(played):
    import coal

    states, records = played
    saw_blocked = False
    for before, rec in zip(states, records):
        if rec["dot"] is None:
            continue
        other = before["players"][1 - rec["player"]]
        och = load_character(other["character"])
        gm = pin.GeometryModel()
        for go in och.collision_model.geometryObjects:
            gm.addGeometryObject(go)
        pos = matlib.dot_position(before["mat"], rec["dot"])
        h = before["options"]["block_height"]
        k = gm.addGeometryObject(pin.GeometryObject("column", 0, 0, pin.SE3(np.eye(3), pos + [0, 0, h / 2]),
                                                    coal.Cylinder(before["mat"]["dot_radius"], h)))
        for i in range(k):
            gm.addCollisionPair(pin.CollisionPair(i, k))
        assert not pin.computeCollisions(och.model, och.model.createData(), gm, pin.GeometryData(gm),
                                         np.array(other["q"]), False)
        saw_blocked |= any(c["result"] == "blocked by the other player"
                           for a in rec["attempts"] for c in a["candidates"])
    assert saw_blocked, "the game never met a blocked dot: the check above proved nothing"


def test_play_turn_leaves_its_input_untouched_and_refuses_bad_moves(played):
    states, _ = played
    st = states[0]
    frozen = json.dumps(st, sort_keys=True)
    for kwargs, field in [({"effector": "tail"}, "effector"), ({"dot": "red-1"}, "effector"),
                          ({"effector": "left_foot", "dot": "purple-9"}, "dot"),
                          ({"effector": "left_foot", "dot": st["players"][1]["contacts"]["lf_foot"]}, "dot"),
                          ({"effector": "left_foot", "action": "lift"}, "action"),
                          ({"effector": "left_foot", "action": "jump"}, "action")]:
        with pytest.raises(game.GameInputError) as exc:
            game.play_turn(st, **kwargs)
        assert exc.value.field == field, kwargs
    assert json.dumps(st, sort_keys=True) == frozen
    finished = dict(st, status="finished")
    with pytest.raises(game.GameInputError) as exc:
        game.play_turn(finished)
    assert exc.value.field == "game"
    assert "rng" not in game.public_state(st)


def test_a_player_without_a_feasible_move_falls_and_loses():
    from tests.games import refused_effector_draw

    # an effector-only draw with no solution, respins asked for but none allowed
    seed, effector, colour, _ = refused_effector_draw()
    st = game.new_game(("talos", "hyq"), seed, {"max_respins": 0})
    st2, rec = game.play_turn(st, effector, respin=True)
    assert rec["outcome"] == "fell" and rec["dot"] is None and rec["respun_because"] is None
    assert rec["spin"]["colour"] == colour
    assert st2["status"] == "finished"
    assert st2["result"]["winner"] == 1 and st2["result"]["loser"] == 0
    assert st2["players"][0]["fallen"]
    with pytest.raises(game.GameInputError):
        game.play_turn(st2)


def test_an_explicit_impossible_move_is_refused_with_its_reason_and_the_game_unchanged():
    st = game.new_game(("talos", "hyq"), 0)
    frozen = json.dumps(st, sort_keys=True)
    # red-5 is at the far end of the mat, under nothing, free, but far out of Talos's reach
    assert "red-5" not in game.occupied_dots(st)
    with pytest.raises(game.MoveInfeasible) as exc:
        game.play_turn(st, "left_foot", "red-5")
    err = exc.value
    assert isinstance(err, game.GameInputError) and err.field == "dot"
    assert "reach" in err.reason and "reach" in err.plain and "red-5" in err.message
    assert [(a["effector"], a["colour"], a["explicit"]) for a in err.attempts] == [("left_foot", "red", True)]
    assert err.attempts[0]["candidates"] == [{"dot": "red-5", "result": err.reason}]
    # nothing was played: state, turn and the spinner's generator are as they were
    assert json.dumps(st, sort_keys=True) == frozen
    # the player chooses again: a legal move from the same state is played
    st2, rec = game.play_turn(st, "left_foot", "blue-1")
    assert rec["outcome"] == "moved" and rec["dot"] == "blue-1" and st2["turn"] == 1
    assert rec["respun_because"] is None


def test_an_explicit_lift_without_static_support_is_refused_and_respin_needs_an_effector_alone():
    # a lift margin deeper than any one sole: no Talos foot may be lifted, by rule
    st = game.new_game(("talos", "hyq"), 0, {"lift_spins": True, "lift_margin": 0.3})
    frozen = json.dumps(st, sort_keys=True)
    with pytest.raises(game.MoveInfeasible) as exc:
        game.play_turn(st, "left_foot", action="lift")
    assert exc.value.field == "effector" and "support" in exc.value.message
    assert exc.value.attempts[0]["action"] == "lift"
    for kwargs in ({"effector": "left_foot", "dot": "blue-1"}, {"effector": "left_foot", "action": "lift"}):
        with pytest.raises(game.GameInputError) as exc:
            game.play_turn(st, respin=True, **kwargs)
        assert exc.value.field == "respin" and not isinstance(exc.value, game.MoveInfeasible)
    with pytest.raises(game.GameInputError) as exc:
        game.play_turn(st, "left_foot", respin="yes")
    assert exc.value.field == "respin"
    assert json.dumps(st, sort_keys=True) == frozen


def test_an_effector_without_a_dot_is_refused_unless_the_player_asks_for_respins():
    from tests.games import refused_effector_draw

    seed, effector, colour, reason = refused_effector_draw()
    st = game.new_game(("talos", "hyq"), seed)
    frozen = json.dumps(st, sort_keys=True)
    with pytest.raises(game.MoveInfeasible) as exc:
        game.play_turn(st, effector)
    assert exc.value.field == "effector" and exc.value.reason == reason
    assert colour in exc.value.message and "spinner" in exc.value.message
    assert json.dumps(st, sort_keys=True) == frozen
    # the same request again gets the same colour: the spinner did not move
    with pytest.raises(game.MoveInfeasible) as again:
        game.play_turn(st, effector)
    assert again.value.attempts[0]["colour"] == colour
    st2, rec = game.play_turn(st, effector, respin=True)
    assert rec["attempts"][0]["effector"] == effector and rec["attempts"][0]["colour"] == colour
    assert rec["attempts"][0]["explicit"] and rec["attempts"][0]["result"] == reason
    if rec["outcome"] == "fell":
        pytest.skip("no respin of this draw had a solution either")
    assert rec["outcome"] == "respun" and len(rec["attempts"]) >= 2
    because = rec["respun_because"]
    assert because["effector"] == effector and because["colour"] == colour and because["action"] == "place"
    assert because["planner_reason"] == reason and because["reason"] == game.plain_reason(reason)
    assert because["text"] == f"{effector} {colour}: {because['reason']}"
    # the respins follow the spinner: the drawn move is not the refused one
    assert (rec["spin"]["effector"], rec["spin"]["colour"]) != (effector, colour)
    assert not rec["spin"]["explicit"]


def test_a_respun_move_says_why_in_player_words(played):
    _, records = played
    respun = [r for r in records if r["outcome"] == "respun"]
    assert respun, "the seeded game has no respun move"
    for rec in records:
        because = rec["respun_because"]
        if rec["outcome"] != "respun":
            assert because is None
            continue
        first = rec["attempts"][0]
        assert (because["effector"], because["colour"], because["action"]) == \
            (first["effector"], first["colour"], first["action"])
        assert because["planner_reason"] == first["result"]
        # no planner jargon: body names, millimetres, "COM"
        words = because["reason"]
        assert words and "_" not in words and "mm" not in words and "COM" not in words, words


def test_planner_reasons_read_as_player_words():
    cases = {
        "no reachable dot of that colour": "no dot of that colour is within reach",
        "no free dot of that colour": "every dot of that colour is taken or blocked",
        "gripper_right_fingertip_3_link_0 collides with an obstacle (mat, -0.3 mm)":
            "the body would touch the mat",
        "arm_left_4_link_0 collides with the other character (base_link, -2.0 mm)":
            "the body would touch the other player",
        "COM tracking error 2.3 cm (tracking stopped at 2.54 s of 6.61 s)":
            "the body cannot follow a balanced path there",
        "lifted effector only 41 mm clear of the mat": "the limb cannot lift clear of the mat",
        "no COM trajectory: 2PAC control point outside the window's kinematic polytope":
            "no balanced path for the body within the limbs' reach",
        "a foot sphere sinks 2.5 mm into the mat": "the body would touch the mat",
        "joint accelerations of 41 rad/s^2 (at most 40)": "the limbs would have to jerk",
    }
    for planner, words in cases.items():
        assert game.plain_reason(planner) == words
    assert game.plain_reason("something new") and game.plain_reason(None)


def test_an_explicit_move_is_played_on_the_dot_chosen():
    st = game.new_game(("talos", "hyq"), 0)
    st2, rec = game.play_turn(st, "left_foot", "blue-1")
    assert rec["outcome"] == "moved" and rec["dot"] == "blue-1" and rec["spin"]["explicit"]
    assert st2["players"][0]["contacts"]["left_foot"] == "blue-1"
    assert st2["to_move"] == 1 and st2["turn"] == 1


LIFT_GAME = (3, {"lift_spins": True, "lift_probability": 1.0})


def _play_lift_game(turns=6):
    seed, opts = LIFT_GAME
    st = game.new_game(("talos", "hyq"), seed, opts)
    states, records = [st], []
    for _ in range(turns):
        if st["status"] != "playing":
            break
        st, rec = game.play_turn(json.loads(json.dumps(st)))
        states.append(st)
        records.append(rec)
    return states, records


@pytest.fixture(scope="module")
def lift_played():
    return _play_lift_game()


def test_no_draw_is_drawn_twice_in_a_turn_of_a_seeded_lift_game(lift_played):
    # on main this game drew the same failed lifts of left_foot and right_hand three times
    # each at turn 2, and fell there
    _, records = lift_played
    assert len(records) >= 4
    for rec in records:
        keys = [game.draw_key(a) for a in rec["attempts"]]
        assert len(keys) == len(set(keys)), (rec["turn"], keys)
    assert any(a["action"] == "lift" and a["result"] != "moved" for r in records for a in r["attempts"]), \
        "no lift failed in this game: the rule was not exercised"


def test_a_seeded_lift_game_replays_exactly(lift_played):
    # the first turns, replayed: each depends on all before it (the default run's time budget)
    states, records = lift_played
    n = min(3, len(records))
    again_states, again = _play_lift_game(n)
    assert [strip_timings(r) for r in again] == [strip_timings(r) for r in records[:n]]
    assert json.dumps(again_states, sort_keys=True) == json.dumps(states[: n + 1], sort_keys=True)


def test_lift_spins_never_leave_a_character_without_static_support(lift_played):
    from planner.game.contact_planner import phase_of
    from planner.game.turn import base_yaw
    from tests.test_contact_planner import static_com_lp

    lifts = 0
    for st, rec in zip(lift_played[0][1:], lift_played[1]):
        if rec["outcome"] == "fell":
            break
        p = st["players"][rec["player"]]
        ch = load_character(p["character"])
        if rec["spin"]["action"] == "lift":
            lifts += 1
            assert rec["dot"] is None and p["contacts"][rec["spin"]["effector"]] is None
        phase = phase_of(ch, p["placements"], base_yaw(p["q"]))
        assert static_com_lp(phase, ch.mass, com=p["com"]) is not None
    assert lifts >= 1


def test_twister_play_prints_a_line_per_turn_and_json_records():
    import io

    from planner.game import scripted as play

    out, err = io.StringIO(), io.StringIO()
    assert play.run(play.LocalSession(), ["talos", "hyq"], 0, {}, 2, False, out, err) == 0
    lines = out.getvalue().splitlines()
    turns = [ln for ln in lines if ln.startswith("turn ")]
    assert 1 <= len(turns) <= 2 and "talos" in turns[0] and "ms]" in turns[0]
    assert "spins answered" in lines[-1]
    out, err = io.StringIO(), io.StringIO()
    play.run(play.LocalSession(), ["talos", "hyq"], 0, {}, 2, True, out, err)
    records = [json.loads(ln) for ln in out.getvalue().splitlines()]
    assert records and all({"turn", "spin", "outcome", "motion", "timings_ms"} <= set(r) for r in records)
    summary = json.loads(err.getvalue().splitlines()[-1])["summary"]
    assert summary["turns"] == len(records)
    assert play.parse_options(["lift_spins=true", "spacing=0.4"]) == {"lift_spins": True, "spacing": 0.4}
    with pytest.raises(game.GameInputError):
        play.parse_options(["nonsense"])


def test_a_foot_moved_far_gets_air_time_for_its_travel_and_is_tracked():
    """A far step keeps the foot in the air at least 1.875 x travel / effector_speed (the
    minimum-jerk peak at the nominal speed), or half the move when that is shorter, instead
    of 2PAC's bare minimum swing; the foot's speed is measured on the frames."""
    from planner.centroidal import trajectory
    from planner.centroidal.contacts import Contact, Phase
    from planner.centroidal.kinematics import effector_contact, phase_polytope
    from planner.game import turn
    from planner.game.contact_planner import static_com_target
    from planner.wholebody.collision import mat_obstacle
    from planner.wholebody.ik import solve_posture
    from planner.wholebody.motion import MotionRequest, generate_motion

    ch = load_character("talos")
    mat = mat_obstacle(2.5, 2.5, 0.02)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    p1 = Phase(tuple(effector_contact(ch, e, data) for e in ch.reference_contacts))
    c = p1.contact("right_foot")
    target = c.translation + np.array([0.3, -0.1, 0.0])
    phases = [p1, p1.without("right_foot"),
              p1.with_contact(Contact("right_foot", c.rotation, target, c.local_points, c.friction))]
    K = [phase_polytope("talos", p) for p in phases]
    c0 = pin.centerOfMass(ch.model, data, ch.q_ref).copy()
    goal_com = static_com_target(phases[-1], K[-1], ch.mass, c0)
    goal = solve_posture("talos", ch.q_ref, phases[-1], com_target=goal_com, obstacles=[mat])
    assert goal.ok, goal.reason
    law = trajectory.Timing(configuration_time=trajectory.configuration_time(ch.model, ch.q_ref, goal.q))
    bare = trajectory.plan(phases, c0, K, ch.mass, mode="2pac", goals=[None, None, goal_com], timing=law)
    curve = trajectory.plan(phases, c0, K, ch.mass, mode="2pac", goals=[None, None, goal_com],
                            timing=turn._with_swing_time(law, phases, "right_foot"))
    travel = math.dist(target, c.translation)
    air = float(curve.switch_times[1] - curve.switch_times[0])
    assert air >= min(1.875 * travel / law.effector_speed, 0.5 * curve.duration) - 0.02
    assert air > float(bare.switch_times[1] - bare.switch_times[0]) + 0.2
    m = generate_motion(MotionRequest("talos", ch.q_ref, curve=curve, q_goal=goal.q, obstacles=[mat]))
    assert m.ok, m.reason

    def peak_speed(motion):
        P = []
        for q in motion.q:
            pin.framesForwardKinematics(ch.model, data, q)
            P.append(data.oMf[ch.effector("right_foot").frame_id].translation.copy())
        return float(np.max(np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff(motion.times)))

    fast = generate_motion(MotionRequest("talos", ch.q_ref, curve=bare, q_goal=goal.q, obstacles=[mat]))
    # the same path in more time: the foot's peak speed falls with the air time
    assert peak_speed(m) < 0.7 * peak_speed(fast)


def test_a_move_style_picks_other_transition_points_and_is_recorded():
    """Styles are the paper's transition costs (section 7.3): 'groovy' swings the COM sideways
    at the transition where 'nearest' (the default) keeps it near the previous COM."""
    import numpy as np

    from tests.games import seeded_records

    plain = seeded_records(("talos", "hyq"), 1, 1)[0]
    assert plain["style"] == "nearest" and plain["outcome"] == "moved"
    state = game.new_game(["talos", "hyq"], 1)
    _, groovy = game.play_turn(state, plain["spin"]["effector"], plain["dot"], style="groovy")
    assert groovy["style"] == "groovy" and groovy["dot"] == plain["dot"]
    start = np.asarray(plain["motion"]["com"][0])
    side = lambda rec: abs(np.asarray(rec["transitions"][0]["point"])[1] - start[1])
    assert side(groovy) > side(plain) + 0.05, (side(groovy), side(plain))
    with pytest.raises(game.GameInputError) as exc:
        game.play_turn(state, style="moonwalk")
    assert exc.value.field == "style"
