"""Meshcat wire format: our fast packing is exactly what meshcat's own classes produce."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import umsgpack
from meshcat.commands import SetTransform
from meshcat.path import Path

from server import meshcat_wire as wire


def _random_placements(rng, n):
    return np.stack([pin.SE3.Random().homogeneous for _ in range(n)])


def test_transform_packer_bytes_equal_meshcat_settransform_packing():
    rng = np.random.default_rng(0)
    paths = [f"/twister/players/0/joint_{k}" for k in range(7)] + ["/a/b/c"]
    packer = wire.TransformPacker(paths)
    for _ in range(5):
        Ms = _random_placements(rng, len(paths))
        msgs = wire.unbundle(packer.bundle(Ms))
        assert len(msgs) == len(paths)
        for p, M, msg in zip(paths, Ms, msgs):
            expected = umsgpack.packb(SetTransform(M, Path(tuple(p.strip("/").split("/")))).lower())
            assert msg == expected


def test_frames_packed_at_once_equal_meshcat_packing_frame_by_frame():
    rng = np.random.default_rng(1)
    paths = [f"/twister/players/1/j{k}" for k in range(5)] + ["/twister/players/1/a_longer_joint_name"]
    frames = np.stack([_random_placements(rng, len(paths)) for _ in range(4)])
    bundles = wire.TransformPacker(paths).bundles(frames)
    assert len(bundles) == len(frames)
    for Ms, blob in zip(frames, bundles):
        for p, M, msg in zip(paths, Ms, wire.unbundle(blob)):
            assert msg == umsgpack.packb(SetTransform(M, Path(tuple(p.strip("/").split("/")))).lower())


def test_packed_transform_decodes_to_the_column_major_matrix():
    M = pin.SE3.Random().homogeneous
    (msg,) = wire.unbundle(wire.TransformPacker(["/x/y"]).bundle(M[None]))
    d = umsgpack.unpackb(msg)
    assert d["type"] == "set_transform" and d["path"] == "/x/y"
    # three.js reads matrices column by column
    assert np.array_equal(np.array(d["matrix"]).reshape(4, 4).T, M)


def test_bundle_round_trip_and_truncation_is_detected():
    msgs = [b"", b"a", bytes(range(256)) * 3, wire.delete("/twister/move")]
    blob = wire.bundle(msgs)
    assert wire.unbundle(blob) == msgs
    assert len(blob) == sum(4 + len(m) for m in msgs)
    with pytest.raises(ValueError):
        wire.unbundle(blob[:-1])


def test_set_object_message_is_meshcat_set_object():
    from meshcat import geometry as mg

    d = umsgpack.unpackb(wire.set_object("/twister/thing", mg.Sphere(0.5)))
    assert d["type"] == "set_object" and d["path"] == "/twister/thing"
    assert d["object"]["geometries"][0]["type"] == "SphereGeometry"
    assert d["object"]["geometries"][0]["radius"] == 0.5
