"""Scene geometry: poses place the visual meshes where Pinocchio puts them; the mat's dots."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planner.characters import load_character
from planner.game import mat as matlib
from server import scene
from tests.service.helpers import decoded, matrices


@pytest.mark.parametrize("name", ["hyq", "talos"])
def test_pose_places_every_visual_geometry_where_pinocchio_puts_it(name):
    ch = load_character(name)
    rng = np.random.default_rng(1)
    q = pin.randomConfiguration(ch.model, -np.ones(ch.model.nq), np.ones(ch.model.nq))
    q[:3] = rng.normal(size=3)
    joints = matrices(scene.pose_bundle(name, 1, q))
    objects = decoded(scene.player_objects(name, 1))
    local = {d["path"]: np.array(d["matrix"]).reshape(4, 4).T for d in objects
             if d["type"] == "set_transform"}
    # independent: geometry placements from Pinocchio's GeometryData
    data, gdata = ch.model.createData(), pin.GeometryData(ch.visual_model)
    pin.updateGeometryPlacements(ch.model, data, ch.visual_model, gdata, q)
    checked = 0
    for k, g in enumerate(ch.visual_model.geometryObjects):
        p = f"{scene.player_path(1)}/{ch.model.names[g.parentJoint]}/{g.name}"
        if p not in local:
            continue
        world = joints[p.rsplit("/", 1)[0]] @ local[p]
        if type(g.geometry).__name__ in ("Cylinder", "Capsule"):
            # three.js cylinders stand along y, coal's along z: undo that turn
            world = world @ np.linalg.inv(scene._Y_TO_Z)
        assert np.allclose(world, gdata.oMg[k].homogeneous, atol=1e-9)
        checked += 1
    assert checked >= len(ch.visual_model.geometryObjects) - 1


def test_player_meshes_carry_all_triangles_of_the_visual_model():
    ch = load_character("hyq")
    objs = [d for d in decoded(scene.player_objects("hyq", 0)) if d["type"] == "set_object"]
    tris = 0
    for d in objs:
        for geom in d["object"]["geometries"]:
            if geom["type"] == "BufferGeometry":
                idx = geom["data"]["index"]
                tris += len(idx["array"].data) // 4 // 3
    expected = sum(g.geometry.num_tris for g in ch.visual_model.geometryObjects
                   if hasattr(g.geometry, "num_tris"))
    assert tris == expected > 0
    assert len(objs) == len(ch.visual_model.geometryObjects)


def test_mat_draws_each_dot_at_its_position_in_its_colour():
    m = matlib.layout(0.36, 0.13)
    commands = decoded(scene.mat_objects(m))
    objects = {d["path"]: d for d in commands if d["type"] == "set_object"}
    transforms = {d["path"]: np.array(d["matrix"]).reshape(4, 4).T for d in commands
                  if d["type"] == "set_transform"}
    for dot in m["dots"]:
        p = f"/twister/mat/dots/{dot['id']}"
        obj = objects[p]
        assert obj["object"]["materials"][0]["color"] == scene.DOT_COLOURS[dot["colour"]]
        assert obj["object"]["geometries"][0]["radiusTop"] == pytest.approx(m["dot_radius"])
        assert np.allclose(transforms[p][:2, 3], dot["position"][:2])
        # the disc's axis (three.js y) is the world's vertical
        assert np.allclose(transforms[p][:3, :3] @ [0, 1, 0], [0, 0, 1])
    base = transforms["/twister/mat/base"]
    assert np.isclose(base[2, 3], -0.005)


def test_phase_at_matches_a_brute_force_count_of_switches():
    rng = np.random.default_rng(3)
    switches = np.sort(rng.uniform(0, 3, size=2))
    times = np.linspace(0, 3, 151)
    expected = [sum(t >= s for s in switches) for t in times]
    assert list(scene.phase_at(times, list(switches))) == expected


def test_phase_regions_follow_the_phase_in_force_during_playback():
    ch = load_character("hyq")
    q = ch.q_ref
    record = {"turn": 0, "player": 0, "phases": [], "transitions": [{"point": [0, 0, 0.5], "slack": 0}],
              "com_curve": {"pieces": [{"control_points": [[0, 0, 0.5], [0.1, 0, 0.5], [0.2, 0, 0.5]],
                                        "duration": 1.0}], "switch_times": [0.3, 0.6]}}
    from planner.centroidal.contacts import point_contact

    feet = [point_contact(e, np.eye(3), [x, y, 0.0], 0.6) for e, x, y in
            (("lf_foot", .35, .2), ("rf_foot", .35, -.2), ("lh_foot", -.35, .2), ("rh_foot", -.35, -.2))]
    as_dict = lambda cs: [{"effector": c.effector, "rotation": c.rotation.tolist(),
                           "translation": c.translation.tolist(), "points": c.points.tolist(),
                           "friction": c.friction} for c in cs]
    record["phases"] = [as_dict(feet), as_dict(feet[1:]), as_dict(feet)]
    motion = {"rate": 10, "times": [k / 10 for k in range(11)], "q": [q.tolist()] * 11,
              "com": [[0, 0, 0.5]] * 11}
    view = scene.move_view(record, motion, "hyq", 0)
    assert len(view["frames"]) == 11
    shown = []
    current = None
    for f in view["frames"]:
        for d in decoded(f):
            if d["type"] == "set_property" and d["property"] == "visible" and d["value"]:
                current = int(d["path"].rsplit("phase", 1)[1])
        shown.append(current)
    assert shown == [0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2]
    overlay = {d["path"]: d for d in decoded(view["overlay"])}
    assert "/twister/move/com_curve" in overlay and "/twister/move/transitions/0" in overlay
    # the support region of the three-foot phase lies inside the triangle of its feet
    sup = overlay["/twister/move/phase1/support"]["object"]["geometries"][0]
    pts = np.frombuffer(sup["data"]["attributes"]["position"]["array"].data, np.float32).reshape(-1, 3)
    tri = np.array([[.35, -.2], [-.35, .2], [-.35, -.2]])
    from scipy.spatial import Delaunay

    assert Delaunay(tri).find_simplex(pts[:, :2], tol=1e-6).min() >= 0
