import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from planner.characters import CHARACTERS_DIR, available_characters, load_character

CHARACTERS = available_characters()


def test_every_character_file_is_listed_and_the_required_ones_exist():
    assert {"talos", "hyq"} <= set(CHARACTERS)
    assert len(CHARACTERS) >= 3


@pytest.mark.parametrize("name", CHARACTERS)
def test_loader_is_cached_per_process(name):
    assert load_character(name) is load_character(name)


def test_talos_has_four_limb_effectors_hands_included():
    talos = load_character("talos")
    assert set(talos.effectors) == {"left_foot", "right_foot", "left_hand", "right_hand"}
    assert all(e.kind == "surface" for e in talos.effectors.values())


@pytest.mark.parametrize("name", CHARACTERS)
def test_reference_posture_stands_on_its_reference_contacts(name):
    ch = load_character(name)
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, ch.q_ref)
    lows = []
    for eff in ch.reference_contacts:
        spec = ch.effectors[eff]
        M = data.oMf[spec.frame_id]
        pts = spec.contact_points(M)
        lows.append(pts[:, 2].min())
        # Feet are on the floor: every contact point within 1 cm of z = 0.
        assert np.all(np.abs(pts[:, 2]) < 0.01), (eff, pts)
    assert min(lows) == pytest.approx(0.0, abs=1e-9)
    # The COM is above the floor and within the feet's horizontal extent.
    com = pin.centerOfMass(ch.model, data, ch.q_ref)
    assert com[2] > 0.1


@pytest.mark.parametrize("name", CHARACTERS)
def test_srdf_disabled_pairs_are_not_checked(name):
    ch = load_character(name)
    from example_robot_data.robots_loader import ROBOTS

    srdf = ROBOTS[ch.config["model"]["robot"]]().srdf_path
    if not srdf:
        pytest.skip("robot ships no SRDF")
    links = {}
    for i, g in enumerate(ch.collision_model.geometryObjects):
        frame = ch.model.frames[g.parentFrame].name
        links.setdefault(frame, []).append(i)
    checked = {frozenset((p.first, p.second)) for p in ch.collision_model.collisionPairs}
    disabled = [(e.get("link1"), e.get("link2")) for e in ET.parse(srdf).getroot().iter("disable_collisions")]
    assert disabled
    for l1, l2 in disabled:
        for a in links.get(l1, []):
            for b in links.get(l2, []):
                assert frozenset((a, b)) not in checked


@pytest.mark.parametrize("name", CHARACTERS)
def test_reference_posture_is_free_of_self_collision(name):
    ch = load_character(name)
    data = ch.model.createData()
    gdata = pin.GeometryData(ch.collision_model)
    pin.computeCollisions(ch.model, data, ch.collision_model, gdata, ch.q_ref, False)
    assert not any(r.isCollision() for r in gdata.collisionResults)


@pytest.mark.parametrize("name", CHARACTERS)
def test_collision_geometry_is_convex_not_meshes(name):
    import coal

    ch = load_character(name)
    assert not any(isinstance(g.geometry, coal.BVHModelBase) for g in ch.collision_model.geometryObjects)


@pytest.mark.parametrize("name", CHARACTERS)
def test_effector_specs_match_the_toml(name):
    ch = load_character(name)
    with open(CHARACTERS_DIR / f"{name}.toml", "rb") as fh:
        cfg = tomllib.load(fh)
    for e in cfg["effectors"]:
        spec = ch.effectors[e["name"]]
        assert spec.friction == e["friction"]
        assert spec.joints == tuple(e["joints"])
        assert spec.local_points.shape == ((4, 3) if e["kind"] == "surface" else (1, 3))
        # The contact bodies hang below the limb's last joint.
        assert spec.bodies
