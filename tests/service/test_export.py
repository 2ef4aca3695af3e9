"""A move exported as glTF binary and as CSV: the animation and the rows are the motion's frames
(checked against Pinocchio's kinematics of the recorded configurations)."""
from __future__ import annotations

import csv
import io
import time

import numpy as np
import pinocchio as pin
import pygltflib
import pytest

from planner.characters import load_character


@pytest.fixture(scope="module")
def talos_move(client):
    """(game, turn 0's record, its motion) of the first seed whose Talos move has frames."""
    for seed in range(1, 8):
        g = client.post("/api/games", json={"seed": seed}).json()
        rec = client.post(f"/api/games/{g['id']}/moves",
                          headers={"Authorization": f"Bearer {g['token']}"}).json()
        motion = client.get(f"/api/games/{g['id']}/moves/0/motion").json()
        if motion["q"]:
            return g, rec, motion
    pytest.skip("no first Talos move with frames in seeds 1-7")


def _accessor(doc, blob, k):
    acc = doc.accessors[k]
    view = doc.bufferViews[acc.bufferView]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]
    dtype = np.uint32 if acc.componentType == pygltflib.UNSIGNED_INT else np.float32
    raw = blob[view.byteOffset + (acc.byteOffset or 0):][: acc.count * width * 4]
    return np.frombuffer(raw, dtype).reshape(acc.count, width)


def test_glb_holds_both_players_and_animates_every_link_at_the_frame_times(client, talos_move):
    g, rec, motion = talos_move
    t0 = time.perf_counter()
    r = client.get(f"/api/games/{g['id']}/moves/0/motion.glb")
    ms = 1000 * (time.perf_counter() - t0)
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    print(f"\nexport.glb.bytes {len(r.content)} export.glb.ms {ms:.0f} (Talos, "
          f"{len(motion['q'])} frames)")
    doc = pygltflib.GLTF2.load_from_bytes(r.content)
    blob = doc.binary_blob()
    names = [n.name for n in doc.nodes]
    talos, hyq = load_character("talos"), load_character("hyq")
    # one root turns the game's z-up world into glTF's y-up one: the game's up (z) is y
    (root,) = doc.scenes[0].nodes
    rx, ry, rz, rw = doc.nodes[root].rotation
    R = pin.Quaternion(rw, rx, ry, rz).toRotationMatrix()
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0], atol=1e-9)
    # both characters' meshes are nodes
    assert any(n.startswith("player0_talos") for n in names)
    assert any(n.startswith("player1_hyq") for n in names)
    meshes = [n for n in doc.nodes if n.mesh is not None]
    assert len(meshes) >= len(talos.visual_model.geometryObjects) + len(hyq.visual_model.geometryObjects) - 2
    # one animation: translation and rotation of every link of Talos that carries geometry
    (anim,) = doc.animations
    joints = sorted({gobj.parentJoint for gobj in talos.visual_model.geometryObjects})
    assert len(anim.channels) == 2 * len(joints)
    times = _accessor(doc, blob, anim.samplers[0].input).ravel()
    assert np.allclose(times, motion["times"], atol=1e-6)
    # a link's animated placement is the kinematics of the recorded frame
    data = talos.model.createData()
    k = len(motion["q"]) // 2
    pin.forwardKinematics(talos.model, data, np.asarray(motion["q"][k], float))
    for ch in anim.channels[:6]:
        node = doc.nodes[ch.target.node]
        joint = talos.model.getJointId(node.name.split("/", 1)[1])
        value = _accessor(doc, blob, anim.samplers[ch.sampler].output)[k]
        M = data.oMi[joint]
        if ch.target.path == "translation":
            assert np.allclose(value, M.translation, atol=1e-5)
        else:
            q = pin.Quaternion(M.rotation)
            want = np.array([q.x, q.y, q.z, q.w])
            assert min(np.abs(value - want).max(), np.abs(value + want).max()) < 1e-5


def test_csv_has_time_base_pose_joint_angles_and_com_per_frame(client, talos_move):
    g, rec, motion = talos_move
    r = client.get(f"/api/games/{g['id']}/moves/0/motion.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    head, body = rows[0], rows[1:]
    model = load_character("talos").model
    assert head[:8] == ["time", "base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw"]
    assert head[8:-3] == [model.names[j] for j in range(2, model.njoints)]
    assert head[-3:] == ["com_x", "com_y", "com_z"] and len(body) == len(motion["q"])
    k = len(body) // 3
    values = np.array(body[k], float)
    assert abs(values[0] - motion["times"][k]) < 1e-5
    assert np.allclose(values[1:-3], motion["q"][k], atol=1e-5)
    assert np.allclose(values[-3:], motion["com"][k], atol=1e-5)


def test_export_of_a_missing_move_names_the_field(client, talos_move):
    g, _, _ = talos_move
    for ext in ("glb", "csv"):
        r = client.get(f"/api/games/{g['id']}/moves/99/motion.{ext}")
        assert r.status_code == 404 and r.json()["field"] == "turn"
        r = client.get(f"/api/games/{g['id']}/moves/-1/motion.{ext}")
        assert r.status_code == 422 and r.json()["field"] == "turn"
    assert client.get("/api/games/nope/moves/0/motion.glb").status_code == 404
