"""Kinematic COM constraints: the offline build and the run-time polytopes (paper 4.2)."""
import functools
import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import linprog

from planner.centroidal import build_constraints as bc, kinematics
from planner.centroidal.contacts import Phase, point_contact, surface_contact
from planner.centroidal.settings import CHUNK, DEFAULT_MAX_FACETS
from planner.characters import available_characters, load_character

CHARACTERS = available_characters()


@functools.cache
def small_build(name, samples=2000, seed=7):
    return bc.build(name, samples=samples, seed=seed, workers=1, keep_configurations=True)


def committed(name):
    path = kinematics.constraints_file(name)
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def in_convex_hull(vertices, x):
    """LP: is x a convex combination of the vertices? (independent of the H-representation)"""
    n = vertices.shape[0]
    res = linprog(np.zeros(n), A_eq=np.vstack([vertices.T, np.ones(n)]),
                  b_eq=np.append(x, 1.0), bounds=(0, None), method="highs")
    return res.status == 0


def com_in_frame_by_hand(character, data, spec):
    """COM in a contact frame, from scratch: R^T (c - p) with the documented frame."""
    c = np.array(data.com[0])
    M = data.oMf[spec.frame_id]
    R = M.rotation if spec.is_surface else data.oMi[1].rotation
    return np.linalg.solve(R, c - M.translation)


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# ---------------------------------------------------------------------------------- build

@pytest.mark.parametrize("name", CHARACTERS)
def test_every_retained_sample_lies_inside_its_own_hull(name):
    arrays, s = small_build(name)
    assert s.kept > 50
    rng = np.random.default_rng(0)
    for k, eff in enumerate(s.effectors):
        A, b = arrays[f"{eff}.A"], arrays[f"{eff}.b"]
        pts = s.com[:, k]
        assert np.max(pts @ A.T - b) <= 1e-9
        # V-representation: a few samples are convex combinations of the stored vertices
        for i in rng.choice(len(pts), 5, replace=False):
            assert in_convex_hull(arrays[f"{eff}.vertices"], pts[i])
            assert in_convex_hull(arrays[f"{eff}.hull_vertices"], pts[i])


@pytest.mark.parametrize("name", CHARACTERS)
def test_polytope_rows_are_unit_distinct_and_each_touches_a_sample(name):
    """A polytope that merely contains the samples could be huge: every plane must support them."""
    arrays, s = small_build(name)
    for k, eff in enumerate(s.effectors):
        A, b = arrays[f"{eff}.A"], arrays[f"{eff}.b"]
        assert A.shape[0] <= DEFAULT_MAX_FACETS
        assert np.allclose(np.linalg.norm(A, axis=1), 1.0)
        rows = np.hstack([A, b[:, None]])
        gaps = np.linalg.norm(rows[:, None] - rows[None], axis=2) + np.eye(len(rows))
        assert gaps.min() > 1e-9
        support = (s.com[:, k] @ A.T).max(axis=0)
        assert np.allclose(support, b, atol=1e-9)


def test_build_keeps_only_collision_free_samples_and_records_their_com():
    ch = load_character("talos")
    arrays, s = small_build("talos")
    assert s.configurations.shape == (s.kept, ch.model.nq)
    assert 0 < s.kept < s.drawn  # Talos does collide with itself in uniform samples
    data = ch.model.createData()
    gdata = pin.GeometryData(ch.collision_model)
    for i in np.random.default_rng(1).choice(s.kept, 25, replace=False):
        q = s.configurations[i]
        assert not pin.computeCollisions(ch.model, data, ch.collision_model, gdata, q, False)
        assert np.all(q[7:] >= ch.model.lowerPositionLimit[7:])
        assert np.all(q[7:] <= ch.model.upperPositionLimit[7:])
        pin.centerOfMass(ch.model, data, q)
        pin.framesForwardKinematics(ch.model, data, q)
        for k, spec in enumerate(ch.effectors.values()):
            assert np.allclose(s.com[i, k], com_in_frame_by_hand(ch, data, spec), atol=1e-12)


def test_rejected_share_matches_an_independent_collision_count():
    """Uniform draws here and in the build collide at the same rate (binomial tolerance)."""
    ch = load_character("talos")
    _, s = small_build("talos")
    data = ch.model.createData()
    gdata = pin.GeometryData(ch.collision_model)
    rng = np.random.default_rng(99)
    lo, hi = ch.model.lowerPositionLimit[7:], ch.model.upperPositionLimit[7:]
    n, free = 1500, 0
    for _ in range(n):
        q = np.concatenate([[0, 0, 0, 0, 0, 0, 1], rng.uniform(lo, hi)])
        free += not pin.computeCollisions(ch.model, data, ch.collision_model, gdata, q, True)
    p1, p2 = s.kept / s.drawn, free / n
    sigma = math.sqrt(p2 * (1 - p2) * (1 / n + 1 / s.drawn))
    assert abs(p1 - p2) < 4 * sigma


def test_workers_do_not_change_the_samples():
    a = bc.sample("hyq", samples=2 * CHUNK + 100, seed=3, workers=1)
    b = bc.sample("hyq", samples=2 * CHUNK + 100, seed=3, workers=2)
    assert a.kept == b.kept and np.array_equal(a.com, b.com)


def test_merge_facets_turns_a_triangulated_cube_into_six_planes():
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    inner = np.random.default_rng(0).uniform(0.1, 0.9, (50, 3))
    hull = bc.convex_hull(np.vstack([corners, inner]))
    assert hull.A.shape[0] == 6
    assert sorted(map(tuple, np.round(hull.A, 9))) == sorted(
        map(tuple, np.vstack([np.eye(3), -np.eye(3)])))


def test_reduced_sphere_hull_contains_every_point_and_reports_its_excess():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(4000, 3))
    P /= np.linalg.norm(P, axis=1)[:, None]
    hull = bc.convex_hull(P)
    assert hull.A.shape[0] > 100
    red = bc.reduce_hull(hull, max_facets=60, tolerance=0.0)
    assert red.A.shape[0] <= 60
    assert np.max(P @ red.A.T - red.b) <= 1e-12
    # the hull lies in the unit ball, so a vertex at radius r is >= r - 1 from it
    radii = np.linalg.norm(red.vertices, axis=1)
    assert red.excess >= radii.max() - 1.0 - 1e-9
    # 60 well-placed planes around a unit sphere stay within ~15 cm of it
    assert red.excess < 0.2


def test_cli_writes_the_file_with_its_provenance(tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    out = tmp_path / "hyq.npz"
    args = parser.parse_args(["hyq", "--samples", "1500", "--seed", "5", "--workers", "1",
                              "--out", str(out)])
    assert bc.main(args) == 0
    err = capsys.readouterr().err
    assert "1500/1500 samples" in err and "s left" in err
    with np.load(out) as z:
        assert int(z["samples"]) == 1500 and int(z["seed"]) == 5
        assert 0 < int(z["kept"]) <= 1500
        assert "T" in str(z["date"]) and "hyq" in str(z["source_model"])
        assert set(map(str, z["effectors"])) == set(load_character("hyq").effectors)


@pytest.mark.parametrize("argv, field", [
    (["hyq", "--samples", "0"], "--samples"),
    (["hyq", "--workers", "0", "--samples", "10"], "--workers"),
    (["hyq", "--max-facets", "3"], "--max-facets"),
    (["nobody"], "nobody"),
])
def test_cli_rejects_bad_input_naming_the_field(argv, field, tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    bc.add_arguments(parser)
    args = parser.parse_args(argv + ["--out", str(tmp_path / "x.npz")])
    assert bc.main(args) == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


# ------------------------------------------------------------------------- committed files

@pytest.mark.parametrize("name", CHARACTERS)
def test_committed_file_covers_every_effector_with_its_provenance(name):
    z = committed(name)
    assert set(map(str, z["effectors"])) == set(load_character(name).effectors)
    assert int(z["kept"]) <= int(z["samples"])
    info = kinematics.constraints_info(name)
    assert info["samples"] == int(z["samples"])
    assert set(info["settings"]["effectors"]) == set(load_character(name).effectors)
    for eff in map(str, z["effectors"]):
        P = kinematics.effector_polytope(name, eff)
        assert P.A.shape[0] <= info["settings"]["max_facets"]
        # V- and H-representations agree: vertices inside, every plane holds a vertex,
        # and the stored exact-hull vertices (the samples' extremes) are inside too
        slack = P.vertices @ P.A.T - P.b
        assert slack.max() <= 1e-9 and np.all(slack.max(axis=0) >= -1e-9)
        assert np.max(z[f"{eff}.hull_vertices"] @ P.A.T - P.b) <= 1e-9


def assert_fresh_samples_inside_committed(name, s):
    """Fresh uniform samples lie in the committed polytopes, up to the hull's sampling error.

    A hull of n samples is not the reachable set: a new sample falls outside it with
    probability E[#hull vertices] / (n + 1) (Efron), by a little. So we check (a) the
    count outside the committed exact hull against that rate (binomial, 4 sigma), and (b)
    that nothing is outside the committed polytope by more than 5 cm (~3 % of the hulls'
    1.2-2 m extent; measured worst per character: 28 mm over 20 000 fresh samples, 40 mm
    over 100 000: the tail of uniform sampling in 32 dimensions converges slowly).
    """
    z = committed(name)
    for k, eff in enumerate(s.effectors):
        pts = s.com[:, k]
        P = kinematics.effector_polytope(name, eff)
        assert np.max(pts @ P.A.T - P.b) <= 0.05, eff
        hv = z[f"{eff}.hull_vertices"]
        H = bc.convex_hull(hv)
        outside = int(np.sum(np.max(pts @ H.A.T - H.b, axis=1) > 1e-9))
        expected = len(pts) * len(hv) / (int(z["kept"]) + 1)
        assert outside <= expected + 4 * math.sqrt(expected) + 1, (eff, outside, expected)


@pytest.mark.parametrize("name", CHARACTERS)
def test_fresh_build_with_another_seed_is_inside_the_committed_polytopes(name):
    _, s = bc.build(name, samples=2000, seed=424242, workers=1)
    assert_fresh_samples_inside_committed(name, s)


@pytest.mark.parametrize("name", CHARACTERS)
def test_reference_posture_com_lies_in_its_contacts_polytopes(name):
    ch = load_character(name)
    data = ch.model.createData()
    com = pin.centerOfMass(ch.model, data, ch.q_ref)
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    contacts = []
    for eff in ch.reference_contacts:
        spec = ch.effectors[eff]
        M = data.oMf[spec.frame_id]
        if spec.is_surface:
            contacts.append(surface_contact(eff, M.rotation, M.translation, *spec.half_size,
                                            spec.friction))
        else:
            Rb = data.oMi[1].rotation
            # the contact point: a foot sphere's lowest point, r below its centre
            foot = M.translation - (spec.sphere_radius or 0.0) * np.array([0.0, 0.0, 1.0])
            contacts.append(point_contact(eff, rot_z(math.atan2(Rb[1, 0], Rb[0, 0])),
                                          foot, spec.friction))
    P = kinematics.phase_polytope(name, Phase(tuple(contacts)))
    assert P.A.shape[0] == sum(kinematics.effector_polytope(name, c.effector).A.shape[0]
                               for c in contacts)
    assert P.contains(com)
    # and the helper builds the same contacts
    ref = kinematics.reference_phase(name)
    assert np.allclose(kinematics.phase_polytope(name, ref).b, P.b)
    # a COM 3 m above the mat is out of reach: the polytopes do constrain
    assert not P.contains(com + [0, 0, 3.0])


def test_contact_polytope_moves_local_points_with_the_contact():
    name, eff = "talos", "left_foot"
    K = kinematics.effector_polytope(name, eff)
    inside = K.vertices.mean(axis=0)
    outside = inside + 1.3 * (K.vertices[np.argmax(K.vertices[:, 2])] - inside)
    assert K.contains(inside) and not K.contains(outside)
    R = rot_z(0.7) @ rot_x(-0.4)
    t = np.array([0.3, -1.2, 0.05])
    spec = load_character(name).effectors[eff]
    contact = surface_contact(eff, R, t, *spec.half_size, spec.friction)
    W = kinematics.contact_polytope(name, contact)
    for x in (inside, outside):
        xw = np.array([R[0] @ x, R[1] @ x, R[2] @ x]) + t
        assert W.violation(xw) == pytest.approx(K.violation(x), abs=1e-12)
    assert W.contains(R @ inside + t) and not W.contains(R @ outside + t)


def test_point_contact_frame_turns_with_the_heading():
    name, eff = "hyq", "lf_foot"
    K = kinematics.effector_polytope(name, eff)
    x = K.vertices.mean(axis=0)
    yaw = 2.0
    assert np.allclose(kinematics.heading_rotation(yaw), rot_z(yaw))
    contact = point_contact(eff, kinematics.heading_rotation(yaw), [1.0, 2.0, 0.0], 0.6)
    W = kinematics.contact_polytope(name, contact)
    xw = rot_z(yaw) @ x + [1.0, 2.0, 0.0]
    assert W.violation(xw) == pytest.approx(K.violation(x), abs=1e-12)


def test_phase_polytope_is_the_intersection_of_its_contacts():
    ph = kinematics.reference_phase("hyq")
    P = kinematics.phase_polytope("hyq", ph)
    rng = np.random.default_rng(2)
    c0 = ph.points().mean(axis=0)
    for x in c0 + rng.uniform(-0.6, 0.6, (300, 3)):
        each = all(kinematics.contact_polytope("hyq", c).contains(x) for c in ph.contacts)
        assert P.contains(x) == each
    assert kinematics.phase_polytope("hyq", Phase(())).A.shape[0] == 0


def test_missing_data_file_says_which_command_builds_it(tmp_path, monkeypatch):
    monkeypatch.setattr(kinematics, "CHARACTERS_DIR", tmp_path)
    kinematics._load.cache_clear()
    try:
        with pytest.raises(kinematics.MissingConstraintsError, match="twister build-constraints hyq"):
            kinematics.effector_polytope("hyq", "lf_foot")
    finally:
        kinematics._load.cache_clear()


def test_unknown_effector_names_the_choices():
    with pytest.raises(KeyError, match="left_foot"):
        kinematics.effector_polytope("talos", "tail")


@pytest.mark.slow
@pytest.mark.parametrize("name", CHARACTERS)
def test_larger_fresh_build_is_inside_the_committed_polytopes(name):
    s = bc.sample(name, samples=100_000, seed=31337, workers=2)
    assert_fresh_samples_inside_committed(name, s)
