"""What a game's Meshcat scene shows, as packed Meshcat messages (see server/meshcat_wire.py).

Scene tree:
  /twister/mat/...                       the mat and its coloured dots
  /twister/players/<i>/<joint>/<geom>    each player's visual geometry, grouped by the joint
                                         that carries it (one SetTransform per joint per frame)
  /twister/move/com_curve                the planned COM curve of the last move (its Bezier pieces)
  /twister/move/com_motion               the COM of the frames the move actually played
  /twister/move/transitions/<k>          its transition points
  /twister/move/phase<k>/support         support region of contact phase k (static equilibrium)
  /twister/move/phase<k>/kinematic       kinematic polytope of phase k
During playback only the regions of the phase in force at that frame are visible.

These functions load characters (Pinocchio) and run the planner's public functions, so the
server calls them in a worker process, never on its event loop.
"""

from __future__ import annotations

import functools

import coal
import numpy as np
import pinocchio as pin
from meshcat import geometry as mg

from planner.centroidal.bezier import Bezier
from planner.centroidal.contacts import Contact, Phase
from planner.centroidal.equilibrium import support_region
from planner.centroidal.kinematics import phase_polytope
from planner.characters import load_character
from server import meshcat_wire as wire

ROOT = "/twister"
PLAYER_TINTS = (0xE8833A, 0x3A8FD0)  # player 0 orange, player 1 blue (the page uses the same)
DOT_COLOURS = {"red": 0xD62728, "yellow": 0xF2C500, "blue": 0x1F5FD6, "green": 0x2CA02C}
COM_CURVE_COLOUR = 0xFF00AA
COM_MOTION_COLOUR = 0x202020
TRANSITION_COLOUR = 0xAA00FF
SUPPORT_COLOUR = 0x00B050
KINEMATIC_COLOUR = 0x3060FF
_Y_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])  # three.js
# cylinders have their axis along y; coal's along z


def player_path(index: int) -> str:
    return f"{ROOT}/players/{index}"


# -- characters -------------------------------------------------------------------------------
@functools.cache
def visual_joints(character: str) -> tuple[int, ...]:
    """Joints carrying visual geometry: the ones a pose has to place."""
    ch = load_character(character)
    return tuple(sorted({g.parentJoint for g in ch.visual_model.geometryObjects}))


def joint_paths(character: str, index: int) -> list[str]:
    model = load_character(character).model
    return [f"{player_path(index)}/{model.names[j]}" for j in visual_joints(character)]


@functools.cache
def player_objects(character: str, index: int) -> bytes:
    """Bundle creating player `index`'s meshes (visual model), tinted with the player colour."""
    ch = load_character(character)
    tint = PLAYER_TINTS[index % len(PLAYER_TINTS)]
    msgs = [wire.delete(player_path(index))]
    for g in ch.visual_model.geometryObjects:
        made = _geometry(g.geometry)
        if made is None:
            continue
        geom, local = made
        colour = _tinted(tint, g.meshColor)
        material = mg.MeshPhongMaterial(color=colour, opacity=float(g.meshColor[3]))
        p = f"{player_path(index)}/{ch.model.names[g.parentJoint]}/{g.name}"
        msgs.append(wire.set_object(p, geom, material))
        msgs.append(wire.set_transform(p, g.placement.homogeneous @ local))
    return wire.bundle(msgs)


def _tinted(tint: int, mesh_colour) -> int:
    """The player's colour, darkened like the model's own colour (dark parts stay dark)."""
    shade = float(np.mean(np.asarray(mesh_colour)[:3]))
    shade = 0.35 + 0.65 * shade
    rgb = [((tint >> s) & 0xFF) * shade for s in (16, 8, 0)]
    return (int(rgb[0]) << 16) | (int(rgb[1]) << 8) | int(rgb[2])


def _geometry(geom):
    """(meshcat geometry, local transform) for a coal geometry, None if not drawable."""

    eye = np.eye(4)
    if isinstance(geom, coal.BVHModelBase):
        vertices = np.asarray(geom.vertices(), dtype=np.float32)
        faces = np.array(
            [[t[0], t[1], t[2]] for t in (geom.tri_indices(i) for i in range(geom.num_tris))], dtype=np.uint32
        ).reshape(-1, 3)
        if len(vertices) == 0 or len(faces) == 0:
            return None
        return mg.TriangularMeshGeometry(vertices, faces), eye
    if isinstance(geom, coal.Box):
        return mg.Box((2.0 * np.asarray(geom.halfSide)).tolist()), eye
    if isinstance(geom, coal.Sphere):
        return mg.Sphere(float(geom.radius)), eye
    if isinstance(geom, coal.Capsule):
        # drawn as its cylinder; the rounded caps are a few millimetres of difference
        return mg.Cylinder(
            2.0 * float(geom.halfLength) + 2.0 * float(geom.radius), float(geom.radius)
        ), _Y_TO_Z
    if isinstance(geom, coal.Cylinder):
        return mg.Cylinder(2.0 * float(geom.halfLength), float(geom.radius)), _Y_TO_Z
    if isinstance(geom, coal.Ellipsoid):
        return mg.Ellipsoid(np.asarray(geom.radii).tolist()), eye
    return None


class _Kinematics:
    """Pinocchio data for poses, one per character per process."""

    def __init__(self, character: str):
        ch = load_character(character)
        self.model = ch.model
        self.data = ch.model.createData()
        self.joints = visual_joints(character)

    def placements(self, q) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, float))
        return np.stack([self.data.oMi[j].homogeneous for j in self.joints])


@functools.cache
def _kinematics(character: str) -> _Kinematics:
    return _Kinematics(character)


@functools.cache
def _packer(character: str, index: int) -> wire.TransformPacker:
    return wire.TransformPacker(joint_paths(character, index))


def pose_bundle(character: str, index: int, q) -> bytes:
    """Bundle placing every joint of player `index` for configuration q."""
    return _packer(character, index).bundle(_kinematics(character).placements(q))


def pose_bundles(character: str, index: int, qs) -> list[bytes]:
    """One pose bundle per frame: forward kinematics once per frame, packed all at once."""
    kin, packer = _kinematics(character), _packer(character, index)
    qs = np.asarray(qs, float)
    if len(qs) == 0:
        return []
    return packer.bundles(np.array([kin.placements(q) for q in qs]))


# -- the mat ----------------------------------------------------------------------------------
def mat_objects(mat: dict) -> bytes:
    dots = mat["dots"]
    pos = np.array([d["position"] for d in dots], float)
    r = float(mat["dot_radius"])
    lo, hi = pos.min(axis=0) - 2.5 * r, pos.max(axis=0) + 2.5 * r
    size = hi - lo
    centre = (lo + hi) / 2.0
    thickness = 0.01
    msgs = [
        wire.delete(f"{ROOT}/mat"),
        wire.set_object(
            f"{ROOT}/mat/base", mg.Box([size[0], size[1], thickness]), mg.MeshLambertMaterial(color=0xF4F4F0)
        ),
        wire.set_transform(f"{ROOT}/mat/base", _translation([centre[0], centre[1], -thickness / 2])),
    ]
    for d in dots:
        p = f"{ROOT}/mat/dots/{d['id']}"
        colour = DOT_COLOURS.get(d["colour"], 0x888888)
        msgs.append(wire.set_object(p, mg.Cylinder(0.002, r), mg.MeshLambertMaterial(color=colour)))
        x, y, z = d["position"]
        msgs.append(wire.set_transform(p, _translation([x, y, z + 0.001]) @ _Y_TO_Z))
    return wire.bundle(msgs)


def camera_messages(mat: dict) -> bytes:
    """Look at the mat from a corner, a little above."""
    pos = np.array([d["position"] for d in mat["dots"]], float)
    centre = pos.mean(axis=0)
    extent = float(np.max(pos.max(axis=0) - pos.min(axis=0))) + 1.0
    msgs = [
        wire.set_transform("/Cameras/default", _translation([centre[0], centre[1], 0.5])),
        # the camera object lives in three.js's y-up frame: (x, z_world, -y_world)
        wire.set_property(
            "/Cameras/default/rotated/<object>", "position", [0.55 * extent, 0.6 * extent, 0.75 * extent]
        ),
    ]
    return wire.bundle(msgs)


def _translation(t) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


# -- the last move: COM curve, transitions, constraint regions --------------------------------
def phases_from_record(record: dict):
    """The record's contact phases as planner Phase objects (local points from world points)."""

    phases = []
    for contacts in record.get("phases") or []:
        cs = []
        for c in contacts:
            R = np.asarray(c["rotation"], float)
            t = np.asarray(c["translation"], float)
            pts = np.asarray(c["points"], float).reshape(-1, 3)
            cs.append(Contact(c["effector"], R, t, (pts - t) @ R, float(c["friction"])))
        phases.append(Phase(tuple(cs)))
    return phases


def com_curve_points(com_curve: dict | None, samples_per_piece: int = 40) -> np.ndarray:
    pts = []
    for piece in (com_curve or {}).get("pieces", []):
        curve = Bezier(np.asarray(piece["control_points"], float), float(piece["duration"]))
        pts.append(curve(np.linspace(0.0, curve.duration, samples_per_piece)))
    return np.vstack(pts) if pts else np.zeros((0, 3))


def overlay_messages(record: dict, character: str, motion: dict | None) -> tuple[bytes, int]:
    """(bundle drawing the move's curve, transitions and per-phase regions, number of phases)."""
    msgs = [wire.delete(f"{ROOT}/move")]
    curve = com_curve_points(record.get("com_curve"))
    if len(curve) >= 2:
        msgs.append(wire.set_object(f"{ROOT}/move/com_curve", _line(curve, COM_CURVE_COLOUR)))
    if motion and motion.get("com"):
        com = np.asarray(motion["com"], float)
        if len(com) >= 2:
            msgs.append(wire.set_object(f"{ROOT}/move/com_motion", _line(com, COM_MOTION_COLOUR)))
    for k, tr in enumerate(record.get("transitions") or []):
        p = f"{ROOT}/move/transitions/{k}"
        msgs.append(wire.set_object(p, mg.Sphere(0.025), mg.MeshPhongMaterial(color=TRANSITION_COLOUR)))
        msgs.append(wire.set_transform(p, _translation(tr["point"])))
    phases = phases_from_record(record)
    if phases:
        mass = load_character(character).mass
        for k, phase in enumerate(phases):
            msgs.extend(_phase_regions(k, phase, character, mass))
    return wire.bundle(msgs), len(phases)


def _phase_regions(k: int, phase, character: str, mass: float) -> list[bytes]:
    base = f"{ROOT}/move/phase{k}"
    msgs = []
    region = support_region(phase, mass)
    if not region.empty:
        v = np.asarray(region.vertices, float)[:, :2]
        # a flat prism just above the mat: the COM ground projections that are in equilibrium
        msgs.append(
            wire.set_object(
                f"{base}/support",
                _prism(v, 0.004, 0.03),
                mg.MeshLambertMaterial(color=SUPPORT_COLOUR, opacity=0.45),
            )
        )
    poly = _kinematic_polytope(character, phase)
    if poly is not None and len(poly) >= 4:
        faces = _hull_faces(poly)
        if faces is not None:
            msgs.append(
                wire.set_object(
                    f"{base}/kinematic",
                    mg.TriangularMeshGeometry(poly, faces),
                    mg.MeshLambertMaterial(color=KINEMATIC_COLOUR, opacity=0.18),
                )
            )
    return msgs


def _kinematic_polytope(character: str, phase):
    poly = phase_polytope(character, phase)
    v = getattr(poly, "vertices", None)
    return None if v is None else np.asarray(v, float)


def _hull_faces(points: np.ndarray):
    from scipy.spatial import ConvexHull, QhullError  # ~0.1 s to import: only a region overlay needs it

    try:
        return ConvexHull(points).simplices.astype(np.uint32)
    except (QhullError, ValueError):
        return None


def _prism(poly2d: np.ndarray, z0: float, z1: float):
    n = len(poly2d)
    bottom = np.column_stack([poly2d, np.full(n, z0)])
    top = np.column_stack([poly2d, np.full(n, z1)])
    vertices = np.vstack([bottom, top])
    faces = []
    for i in range(1, n - 1):
        faces.append([0, i + 1, i])
        faces.append([n, n + i, n + i + 1])
    for i in range(n):
        j = (i + 1) % n
        faces.append([i, j, n + j])
        faces.append([i, n + j, n + i])
    return mg.TriangularMeshGeometry(vertices, np.array(faces, dtype=np.uint32))


def _line(points: np.ndarray, colour: int):
    return mg.Line(
        mg.PointsGeometry(np.asarray(points, np.float32).T), mg.LineBasicMaterial(color=colour, linewidth=3)
    )


def phase_visibility(k: int | None, phases: int) -> bytes:
    """Show the regions of phase k only (all hidden when k is None)."""
    return wire.bundle(wire.set_property(f"{ROOT}/move/phase{i}", "visible", i == k) for i in range(phases))


def phase_at(times, switch_times) -> np.ndarray:
    """Index of the contact phase in force at each time (switch_times end phase 0, 1, ...)."""
    return np.searchsorted(np.asarray(switch_times or [], float), np.asarray(times, float), side="right")


def move_view(record: dict, motion: dict | None, character: str, index: int) -> dict:
    """Everything needed to show and play one move: overlay, then one bundle per frame.

    Frames at which the contact phase changes also switch the visible regions, so a viewer
    sees the support region and kinematic polytope of the phase in force.
    """
    overlay, nphases = overlay_messages(record, character, motion)
    frames: list[bytes] = []
    rate = 50.0
    if motion and motion.get("q"):
        rate = float(motion.get("rate") or rate)
        poses = pose_bundles(character, index, motion["q"])
        times = motion.get("times") or [k / rate for k in range(len(poses))]
        switches = (record.get("com_curve") or {}).get("switch_times") or []
        # the curve's switch times are on its own clock: a slowed-down motion's frames say
        # which curve time each was made for
        clock = motion.get("curve_times") or times
        current = None
        for pose, k in zip(poses, phase_at(clock, switches)):
            k = int(min(k, nphases - 1)) if nphases else None
            if k != current:
                pose = phase_visibility(k, nphases) + pose
                current = k
            frames.append(pose)
    last = nphases - 1 if nphases else None
    return {
        "turn": record["turn"],
        "player": index,
        "rate": rate,
        "frames": frames,
        "overlay": overlay + phase_visibility(last, nphases),
    }
