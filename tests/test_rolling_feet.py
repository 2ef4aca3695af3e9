"""Spherical point feet (HyQ, ANYmal) roll: their contact is the foot sphere's lowest point.

The geometry is recomputed here from the collision model (the sphere's centre by forward
kinematics of its parent joint, its radius from the coal shape), not from the planner's
effector specs; the played moves are checked with planner.bench.physics, which takes each
body's lowest point from the recorded q.
"""
import coal
import numpy as np
import pinocchio as pin
import pytest

from planner.bench.physics import check_move
from planner.centroidal.contacts import Phase
from planner.centroidal.kinematics import effector_contact, heading_of
from planner.characters import load_character
from planner.game.contact_planner import contact_at
from planner.wholebody.ik import solve_posture
from tests.games import seeded_records

FOOT_DEPTH = 2e-3        # m: no foot sphere deeper in the mat on any frame
# m: a lifted sphere touching the mat within round-off (the swing's tracking error as it
# comes down to the mat, micrometres) is clear of it, as planner.wholebody.motion counts collisions
ROUND_OFF = 1e-4
Z = np.array([0.0, 0.0, 1.0])


def foot_sphere(ch, effector):
    """The collision sphere the point foot ends in (found by shape, not by the TOML)."""
    spec = ch.effector(effector)
    spheres = [g for g in ch.collision_model.geometryObjects
               if g.name in spec.bodies and isinstance(g.geometry, coal.Sphere)]
    assert len(spheres) == 1, spheres
    return spheres[0]


def sphere_centre(data, g):
    return (data.oMi[g.parentJoint] * g.placement).translation


def lowest_points(ch, q):
    """{effector: lowest point of its foot sphere} at q, by forward kinematics."""
    data = ch.model.createData()
    pin.forwardKinematics(ch.model, data, q)
    out = {}
    for e, spec in ch.effectors.items():
        if spec.kind == "point":
            g = foot_sphere(ch, e)
            out[e] = sphere_centre(data, g) - float(g.geometry.radius) * Z
    return out


def tilted(ch, effector, angles):
    """q_ref with the limb's joints moved by `angles` (rad): the shin no longer vertical."""
    q = ch.q_ref.copy()
    for name, a in zip(ch.effector(effector).joints, angles):
        j = ch.model.joints[ch.model.getJointId(name)]
        q[j.idx_q] += a
    return q


def shin_tilt(ch, effector, q):
    """Angle (rad) the foot body turned by from the reference posture."""
    data = ch.model.createData()
    joint = foot_sphere(ch, effector).parentJoint
    pin.forwardKinematics(ch.model, data, ch.q_ref)
    R0 = data.oMi[joint].rotation.copy()
    pin.forwardKinematics(ch.model, data, q)
    return float(np.linalg.norm(pin.log3(R0.T @ data.oMi[joint].rotation)))


@pytest.mark.parametrize("name", ["hyq", "anymal"])
def test_equilibrium_contact_of_a_tilted_shin_is_the_foot_sphere_lowest_point(name):
    ch = load_character(name)
    e = "lf_foot"
    q = tilted(ch, e, (0.2, 0.3, 0.3))
    assert shin_tilt(ch, e, q) > 0.3
    data = ch.model.createData()
    pin.framesForwardKinematics(ch.model, data, q)
    g = foot_sphere(ch, e)
    expected = sphere_centre(data, g) - float(g.geometry.radius) * Z
    contact = effector_contact(ch, e, data)
    assert np.allclose(contact.points, expected[None, :], atol=1e-9)
    assert np.allclose(contact.normal, Z)
    # the point fixed in the foot that was the lowest in the reference posture is now
    # r (1 - cos tilt) above the mat, where a rolling sphere's lowest point is not
    data0 = ch.model.createData()
    pin.forwardKinematics(ch.model, data0, ch.q_ref)
    fixed_local = data0.oMi[g.parentJoint].actInv(sphere_centre(data0, g) - float(g.geometry.radius) * Z)
    fixed_now = data.oMi[g.parentJoint].act(fixed_local)
    assert fixed_now[2] - expected[2] > 1e-3


@pytest.mark.parametrize("name", ["hyq", "anymal"])
def test_a_posture_with_tilted_shins_keeps_every_foot_sphere_on_its_dot(name):
    ch = load_character(name)
    q0 = ch.q_ref
    heading = heading_of(pin.Quaternion(q0[3:7]).toRotationMatrix())
    feet = lowest_points(ch, q0)
    # the front feet 12 cm forward and the COM lowered: the shins tilt under the body
    placements = {e: p + (np.array([0.12, 0.0, 0.0]) if e.endswith("f_foot") else 0.0)
                  for e, p in feet.items()}
    phase = Phase(tuple(contact_at(ch, e, p, 0.0, heading) for e, p in placements.items()))
    com = pin.centerOfMass(ch.model, ch.model.createData(), q0) + np.array([0.03, 0.0, -0.06])
    res = solve_posture(name, q0, phase, com_target=com)
    assert res.ok, res.reason
    assert max(shin_tilt(ch, e, res.q) for e in placements) > 0.15
    low = lowest_points(ch, res.q)
    for c in phase.contacts:
        assert np.linalg.norm(low[c.effector] - c.points[0]) < 1e-3, c.effector


def assert_foot_spheres_out_of_the_mat(rec):
    """The bench checker's deepest body per frame, and the foot spheres from FK: none
    deeper than FOOT_DEPTH; a lifted sphere clears the mat on the frames strictly inside its
    flight (it may touch within 2 mm on the lift-off and touch-down frames)."""
    ch = load_character(rec["character"])
    check = check_move(rec, rec["character"])
    Q = np.asarray(rec["motion"]["q"], float)
    active = rec["motion"]["contacts"]
    for k, q in enumerate(Q):
        for e, p in lowest_points(ch, q).items():
            assert p[2] >= -FOOT_DEPTH, (rec["turn"], k, e, p[2])
            # the lift-off and touch-down frames: the min-jerk swing creeps within a
            # fraction of a millimetre of the mat for ~0.1 s (5 frames) at either end
            inside = all(e not in active[j] for j in range(k - 5, k + 6) if 0 <= j < len(Q))
            if inside and 0 < k < len(Q) - 1:
                assert p[2] >= -ROUND_OFF, (rec["turn"], k, e, p[2])
    # every body of the character, the shins included
    assert check.penetration.max() <= FOOT_DEPTH, (rec["turn"], check.penetration.max())


@pytest.mark.parametrize("players, seed", [(("anymal", "hyq"), 1)])
def test_no_foot_sphere_sinks_into_the_mat_in_a_seeded_game(players, seed):
    records = seeded_records(players, seed, 8)
    moves = [r for r in records if r["outcome"] != "fell" and r["character"] in ("anymal", "hyq")]
    assert {r["character"] for r in moves} == {"anymal", "hyq"}
    for rec in moves:
        assert_foot_spheres_out_of_the_mat(rec)
