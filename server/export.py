"""Export one move: `GET /api/games/{id}/moves/{turn}/motion.glb` and `.../motion.csv`.

The glTF binary (built with pygltflib) holds both characters' visual meshes as nodes: one node
per joint that carries geometry (its world placement), one child node per visual geometry (its
placement on the joint, its mesh). One animation moves every joint node of the moving player at
the motion's frame times (translation and rotation channels, linear); the other player stands
where it was during the move. Units are metres; the game's frame is z up, glTF's y up, so
everything hangs under one root node turned -90 degrees about x (Blender's importer and
three.js then show the mat flat).

The CSV has one row per frame: time, base position and orientation (quaternion x y z w), every
joint angle by its model name, and the whole-body COM.

Building either loads the characters (Pinocchio), so it runs in a worker process.
"""

from __future__ import annotations

import asyncio
import io
import time
from typing import Annotated

import coal
import numpy as np
import pinocchio as pin
from fastapi import FastAPI, Path as PathParam
from fastapi.responses import Response

from planner.characters import load_character
from planner.game import engine as game
from server import dbcall, live, scene
from server.errors import ApiError

GameId = Annotated[str, PathParam(pattern=live.GAME_ID, description="game id")]
Turn = Annotated[int, PathParam(ge=0, le=live.MAX_TURN, description="turn number, from 0")]


# -- meshes -----------------------------------------------------------------------------------
def _box(half):
    x, y, z = half
    v = np.array([[sx * x, sy * y, sz * z] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    f = [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ]
    return v, np.array(f)


def _cylinder(radius, half_length, n=24):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    v = np.vstack(
        [
            np.column_stack([ring, np.full(n, -half_length)]),
            np.column_stack([ring, np.full(n, half_length)]),
            [[0, 0, -half_length], [0, 0, half_length]],
        ]
    )
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return v, np.array(f)


def _sphere(radius, n=12):
    th, ph = np.meshgrid(
        np.linspace(0, np.pi, n + 1), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False), indexing="ij"
    )
    v = radius * np.column_stack(
        [(np.sin(th) * np.cos(ph)).ravel(), (np.sin(th) * np.sin(ph)).ravel(), np.cos(th).ravel()]
    )
    m = 2 * n
    f = []
    for i in range(n):
        for j in range(m):
            a, b, c, d = i * m + j, i * m + (j + 1) % m, (i + 1) * m + j, (i + 1) * m + (j + 1) % m
            f += [[a, c, d], [a, d, b]]
    return v, np.array(f)


def triangles(geom):
    """(vertices (n, 3), faces (m, 3)) of a coal geometry, None if it has none to draw."""

    if isinstance(geom, coal.BVHModelBase):
        v = np.asarray(geom.vertices(), float)
        f = np.array([[t[0], t[1], t[2]] for t in (geom.tri_indices(i) for i in range(geom.num_tris))])
        return (v, f.reshape(-1, 3)) if len(v) and len(f) else None
    if isinstance(geom, coal.Box):
        return _box(np.asarray(geom.halfSide, float))
    if isinstance(geom, coal.Sphere):
        return _sphere(float(geom.radius))
    if isinstance(geom, (coal.Cylinder, coal.Capsule)):
        return _cylinder(float(geom.radius), float(geom.halfLength))
    return None


# -- glTF ---------------------------------------------------------------------------------------
class _Gltf:
    """A pygltflib document and its one binary buffer, filled array by array."""

    def __init__(self):
        import pygltflib as g  # only an export loads it

        self.g = g
        self.doc = g.GLTF2(scene=0, scenes=[g.Scene(nodes=[])], asset=g.Asset(generator="twister"))
        self.blob = bytearray()

    def accessor(self, arr, kind, target=None, bounds=False) -> int:
        g = self.g
        arr = np.ascontiguousarray(arr, dtype=np.uint32 if kind == "SCALAR_U" else np.float32)
        while len(self.blob) % 4:
            self.blob.append(0)
        view = g.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=arr.nbytes, target=target)
        self.blob.extend(arr.tobytes())
        self.doc.bufferViews.append(view)
        ctype = g.UNSIGNED_INT if kind == "SCALAR_U" else g.FLOAT
        gtype = {"SCALAR_U": g.SCALAR, "SCALAR": g.SCALAR, "VEC3": g.VEC3, "VEC4": g.VEC4}[kind]
        acc = g.Accessor(
            bufferView=len(self.doc.bufferViews) - 1, componentType=ctype, count=len(arr), type=gtype
        )
        if bounds:
            flat = arr.reshape(len(arr), -1)
            acc.min, acc.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1

    def material(self, rgba) -> int:
        g = self.g
        self.doc.materials.append(
            g.Material(
                pbrMetallicRoughness=g.PbrMetallicRoughness(
                    baseColorFactor=[float(c) for c in rgba], metallicFactor=0.0, roughnessFactor=0.8
                )
            )
        )
        return len(self.doc.materials) - 1

    def mesh(self, vertices, faces, material) -> int:
        g = self.g
        pos = self.accessor(vertices, "VEC3", g.ARRAY_BUFFER, bounds=True)
        idx = self.accessor(np.asarray(faces).ravel(), "SCALAR_U", g.ELEMENT_ARRAY_BUFFER)
        self.doc.meshes.append(
            g.Mesh(
                primitives=[
                    g.Primitive(attributes=g.Attributes(POSITION=pos), indices=idx, material=material)
                ]
            )
        )
        return len(self.doc.meshes) - 1

    def node(self, name, parent=None, **kw) -> int:
        self.doc.nodes.append(self.g.Node(name=name, **kw))
        k = len(self.doc.nodes) - 1
        if parent is None:
            self.doc.scenes[0].nodes.append(k)
        else:
            self.doc.nodes[parent].children.append(k)
        return k

    def z_up_root(self) -> int:
        """The root node: the game's z-up world in glTF's y-up one."""
        h = float(np.sqrt(0.5))
        return self.node("twister_world_z_up", rotation=[-h, 0.0, 0.0, h])

    def glb(self) -> bytes:
        self.doc.buffers = [self.g.Buffer(byteLength=len(self.blob))]
        self.doc.set_binary_blob(bytes(self.blob))
        return b"".join(self.doc.save_to_bytes())


def _trs(M):
    """(translation, rotation quaternion x y z w) of a 4x4 placement."""

    q = pin.Quaternion(np.asarray(M[:3, :3], float))
    q.normalize()
    return M[:3, 3].tolist(), [q.x, q.y, q.z, q.w]


def _character_nodes(doc: _Gltf, character: str, index: int, q, world: int) -> list[int]:
    """Joint nodes of one character at configuration q (each with its geometry children)."""

    ch = load_character(character)
    tint = scene.PLAYER_TINTS[index % 2]
    joints = scene.visual_joints(character)
    placements = scene._kinematics(character).placements(q)
    nodes = {}
    root = doc.node(f"player{index}_{character}", world)
    for j, M in zip(joints, placements):
        t, r = _trs(M)
        nodes[j] = doc.node(f"p{index}/{ch.model.names[j]}", root, translation=t, rotation=r)
    for g in ch.visual_model.geometryObjects:
        tri = triangles(g.geometry)
        if tri is None or g.parentJoint not in nodes:
            continue
        shade = scene._tinted(tint, g.meshColor)
        rgba = [((shade >> s) & 0xFF) / 255.0 for s in (16, 8, 0)] + [float(g.meshColor[3])]
        mesh = doc.mesh(tri[0], tri[1], doc.material(rgba))
        t, r = _trs(g.placement.homogeneous)
        doc.node(g.name, nodes[g.parentJoint], translation=t, rotation=r, mesh=mesh)
    return [nodes[j] for j in joints]


def motion_glb(record: dict, motion: dict, other_character: str, other_q) -> bytes:
    """The glTF binary of one move (see the module docstring)."""

    doc = _Gltf()
    me, character = record["player"], record["character"]
    qs = np.asarray(motion["q"], float)
    world = doc.z_up_root()
    moving = _character_nodes(doc, character, me, qs[0], world)
    _character_nodes(doc, other_character, 1 - me, np.asarray(other_q, float), world)
    times = np.asarray(motion["times"], float)
    kin = scene._kinematics(character)
    frames = np.stack([kin.placements(q) for q in qs])  # (frames, joints, 4, 4)
    g = doc.g
    t_acc = doc.accessor(times, "SCALAR", bounds=True)
    samplers, channels = [], []
    for k, node in enumerate(moving):
        trs = [_trs(M) for M in frames[:, k]]
        for path, values, kind in (
            ("translation", [a for a, _ in trs], "VEC3"),
            ("rotation", [b for _, b in trs], "VEC4"),
        ):
            samplers.append(
                g.AnimationSampler(input=t_acc, output=doc.accessor(values, kind), interpolation="LINEAR")
            )
            channels.append(
                g.AnimationChannel(
                    sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=node, path=path)
                )
            )
    doc.doc.animations.append(g.Animation(name=f"turn{record['turn']}", samplers=samplers, channels=channels))
    return doc.glb()


def motion_csv(character: str, motion: dict) -> str:
    """time, base pose, joint angles (by name), COM: one row per frame."""

    model = load_character(character).model
    names = [model.names[j] for j in range(2, model.njoints)]  # 1 is the floating base
    out = io.StringIO()
    out.write(
        ",".join(
            [
                "time",
                "base_x",
                "base_y",
                "base_z",
                "base_qx",
                "base_qy",
                "base_qz",
                "base_qw",
                *names,
                "com_x",
                "com_y",
                "com_z",
            ]
        )
        + "\n"
    )
    for t, q, c in zip(motion["times"], motion["q"], motion["com"]):
        out.write(",".join(f"{x:.6g}" for x in [t, *q, *c]) + "\n")
    return out.getvalue()


def initial_q(players, seed, options, index):
    """A player's configuration before its first move (the game replays from its seed)."""

    return game.new_game(players, seed, options)["players"][index]["q"]


# -- routes ---------------------------------------------------------------------------------------
async def _move_and_motion(s, game_id: str, turn: int):
    row = await s.game_row(game_id)
    record = await dbcall.call(s.store, "get_move", game_id, turn)
    if record is None:
        raise ApiError(404, "not_found", f"game {game_id} has no move {turn}", "turn")
    motion = await asyncio.to_thread(s.store.get_motion, game_id, turn)
    if not motion or not motion.get("q"):
        raise ApiError(
            404, "not_found", f"move {turn} of game {game_id} has no motion (the player fell)", "turn"
        )
    return row, record, motion


async def _other_q(s, row, game_id: str, turn: int, other: int):
    """The other player's configuration during move `turn`: where its last move before it
    ended, or where it started."""
    moves = await asyncio.to_thread(s.store.list_moves, game_id)
    before = [m for m in moves if m["player"] == other and m["turn"] < turn]
    for m in sorted(before, key=lambda m: -m["turn"]):
        motion = await asyncio.to_thread(s.store.get_motion, game_id, m["turn"])
        if motion and motion.get("q"):
            return motion["q"][-1]
    st = row.state
    return await s.workers.views.run(
        initial_q, [p["character"] for p in st["players"]], st["seed"], st["options"], other
    )


def register(app: FastAPI, svc, call) -> None:
    @app.get(
        "/api/games/{game_id}/moves/{turn}/motion.glb",
        tags=["moves"],
        response_class=Response,
        responses={200: {"content": {"model/gltf-binary": {}}}},
    )
    async def motion_glb_route(game_id: GameId, turn: Turn):
        """The move as a glTF binary: both characters' meshes as nodes, one animation moving
        every link of the moving player at the motion's frame times (Blender, three.js)."""
        s = svc()
        row, record, motion = await _move_and_motion(s, game_id, turn)
        other = 1 - record["player"]
        t0 = time.perf_counter()
        other_q = await call(_other_q(s, row, game_id, turn, other))
        body = await call(
            s.workers.views.run(motion_glb, record, motion, row.state["players"][other]["character"], other_q)
        )
        ms = 1000.0 * (time.perf_counter() - t0)
        return Response(
            body,
            media_type="model/gltf-binary",
            headers={
                "Content-Disposition": f'attachment; filename="twister-{game_id}-{turn}.glb"',
                "Server-Timing": f"export;dur={ms:.1f}",
            },
        )

    @app.get(
        "/api/games/{game_id}/moves/{turn}/motion.csv",
        tags=["moves"],
        response_class=Response,
        responses={200: {"content": {"text/csv": {}}}},
    )
    async def motion_csv_route(game_id: GameId, turn: Turn):
        """The move's frames as CSV: time, base pose (x y z, quaternion x y z w), joint angles
        by name (radians), whole-body COM (m)."""
        s = svc()
        _row, record, motion = await _move_and_motion(s, game_id, turn)
        body = await call(s.workers.views.run(motion_csv, record["character"], motion))
        return Response(
            body,
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="twister-{game_id}-{turn}.csv"'},
        )
