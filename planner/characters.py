"""Characters: a TOML file in `characters/` names the model, reference posture and effectors.

`load_character(name)` returns the Pinocchio model, the collision model (meshes replaced by
their convex hulls, SRDF-disabled pairs removed), the visual model and the effector specs,
cached per process. Adding a character is adding a TOML file, not code.
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from example_robot_data.robots_loader import ROBOTS

CHARACTERS_DIR = Path(__file__).resolve().parent.parent / "characters"
# m: how closely a TOML foot sphere (radius, centre) must match the foot's collision sphere:
# loose enough for the decimals a TOML is written with, tight enough that another sphere fails.
SPHERE_TOL = 1e-4


@dataclass(frozen=True)
class EffectorSpec:
    name: str
    frame: str  # name of the contact frame added to the model (z = contact normal)
    parent_frame: str  # the model frame it is attached to
    frame_id: int
    kind: str  # "surface" or "point"
    half_size: tuple[float, float] | None
    friction: float
    joints: tuple[str, ...]
    local_points: np.ndarray  # contact points in the contact frame, (4, 3) or (1, 3)
    bodies: tuple[str, ...]  # collision geometries allowed to touch the mat at this contact
    # Point feet ending in a collision sphere: its radius; the contact frame's origin is then
    # the sphere's centre and the contact point is not fixed in the foot (see contact_points).
    sphere_radius: float | None = None

    @property
    def is_surface(self) -> bool:
        return self.kind == "surface"

    @property
    def is_sphere(self) -> bool:
        return self.sphere_radius is not None

    @functools.cached_property
    def at_origin(self) -> bool:
        """One contact point, at the contact frame's origin (a point foot's sphere centre)."""
        return self.local_points.shape[0] == 1 and not self.local_points.any()

    def contact_points(self, placement: pin.SE3, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
        """World contact points, (k, 3), with the contact frame at `placement`.

        A spherical foot rolls: whatever the shin's tilt, it touches a surface of normal
        `normal` (world z on the flat mat) at its lowest point, r below the centre along
        the normal, not at a point fixed in the foot (which would sink r (1 - cos tilt)).
        """
        if self.is_sphere:
            return (placement.translation - self.sphere_radius * np.asarray(normal, float))[None, :]
        return self.local_points @ placement.rotation.T + placement.translation


@dataclass(frozen=True, eq=False)
class Character:
    name: str
    kind: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    q_ref: np.ndarray  # standing posture, reference contacts on z = 0
    reference_contacts: tuple[str, ...]
    effectors: dict[str, EffectorSpec]
    mass: float
    config: dict  # the parsed TOML, for settings read by later stages
    source: Path

    @property
    def effector_names(self) -> tuple[str, ...]:
        return tuple(self.effectors)

    def effector(self, name: str) -> EffectorSpec:
        try:
            return self.effectors[name]
        except KeyError:
            raise KeyError(
                f"{self.name} has no effector {name!r}; it has {', '.join(self.effectors)}"
            ) from None


def available_characters() -> list[str]:
    return sorted(p.stem for p in CHARACTERS_DIR.glob("*.toml"))


def character_file(name: str) -> Path:
    path = CHARACTERS_DIR / f"{name}.toml"
    if not path.is_file():
        raise KeyError(f"unknown character {name!r}; known: {', '.join(available_characters())}")
    return path


@functools.cache
def load_character(name: str) -> Character:
    path = character_file(name)
    with open(path, "rb") as fh:
        cfg = tomllib.load(fh)
    model, collision, visual, srdf = _load_robot(cfg["model"])
    _narrow_joint_limits(model, cfg["model"].get("joint_limits", {}))
    effectors = {}
    for e in cfg["effectors"]:
        effectors[e["name"]] = _add_effector(model, collision, e)
    q_ref = _reference_posture(model, srdf, cfg["model"].get("reference_state"))
    _convexify(collision)
    ref_contacts = tuple(cfg["model"].get("reference_contacts", effectors))
    q_ref = _put_on_ground(model, q_ref, [effectors[n] for n in ref_contacts])
    _disable_pairs(model, collision, q_ref, cfg.get("collision", {}))
    return Character(
        name=cfg.get("name", name),
        kind=cfg.get("kind", "legged"),
        model=model,
        collision_model=collision,
        visual_model=visual,
        q_ref=q_ref,
        reference_contacts=ref_contacts,
        effectors=effectors,
        mass=float(pin.computeTotalMass(model)),
        config=cfg,
        source=path,
    )


def _load_robot(mcfg):
    loader_cls = ROBOTS[mcfg["robot"]]
    loader = loader_cls()
    robot = loader.robot
    return robot.model, robot.collision_model, robot.visual_model, loader.srdf_path


def _narrow_joint_limits(model, limits):
    """Apply `[model] joint_limits = {NAME = [lower, upper]}` (some URDFs ship none)."""
    for name, bounds in limits.items():
        if not model.existJointName(name):
            raise ValueError(f"[model] joint_limits: joint {name!r} is not in the model")
        joint = model.joints[model.getJointId(name)]
        if joint.nq != 1 or len(bounds) != 2 or not float(bounds[0]) < float(bounds[1]):
            raise ValueError(f"[model] joint_limits.{name}: {bounds} must be [lower, upper] of a 1-dof joint")
        lo = max(float(bounds[0]), float(model.lowerPositionLimit[joint.idx_q]))
        hi = min(float(bounds[1]), float(model.upperPositionLimit[joint.idx_q]))
        if not lo < hi:
            raise ValueError(f"[model] joint_limits.{name}: {bounds} does not overlap the model's own limits")
        model.lowerPositionLimit[joint.idx_q] = lo
        model.upperPositionLimit[joint.idx_q] = hi


def _reference_posture(model, srdf, state):
    if srdf and state:
        pin.loadReferenceConfigurations(model, srdf, False)
        if state not in model.referenceConfigurations:
            raise ValueError(f"reference state {state!r} is not in {srdf}")
        return pin.normalize(model, model.referenceConfigurations[state].copy())
    return pin.neutral(model)


def _add_effector(model, collision, e) -> EffectorSpec:
    parent_name = e["frame"]
    if not model.existFrame(parent_name):
        raise ValueError(f"effector {e['name']}: frame {parent_name!r} is not in the model")
    parent = model.frames[model.getFrameId(parent_name)]
    offset = pin.SE3(
        pin.rpy.rpyToMatrix(np.array(e.get("offset_rpy", [0.0, 0.0, 0.0]), float)),
        np.array(e.get("offset_xyz", [0.0, 0.0, 0.0]), float),
    )
    frame_name = f"contact_{e['name']}"
    fid = model.addFrame(
        pin.Frame(
            frame_name,
            parent.parentJoint,
            model.getFrameId(parent_name),
            parent.placement * offset,
            pin.FrameType.OP_FRAME,
        )
    )
    kind = e["kind"]
    if kind == "surface":
        hx, hy = (float(v) for v in e["half_size"])
        pts = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
        half = (hx, hy)
    elif kind == "point":
        pts, half = np.zeros((1, 3)), None
    else:
        raise ValueError(f"effector {e['name']}: kind must be 'surface' or 'point', not {kind!r}")
    for j in e["joints"]:
        if not model.existJointName(j):
            raise ValueError(f"effector {e['name']}: joint {j!r} is not in the model")
    bodies = _contact_bodies(model, collision, e)
    radius = None
    if "sphere_radius" in e:
        if kind != "point":
            raise ValueError(f"effector {e['name']}: sphere_radius is for point effectors")
        radius = float(e["sphere_radius"])
        _check_sphere(collision, e["name"], parent, offset, radius, bodies)
    return EffectorSpec(
        name=e["name"],
        frame=frame_name,
        parent_frame=parent_name,
        frame_id=fid,
        kind=kind,
        half_size=half,
        friction=float(e["friction"]),
        joints=tuple(e["joints"]),
        local_points=pts,
        bodies=bodies,
        sphere_radius=radius,
    )


def _check_sphere(collision, name, parent, offset, radius, bodies, tol=SPHERE_TOL):
    """The TOML's foot sphere must be a collision sphere of the foot: the contact frame
    (`offset_xyz` from the frame) at its centre, same radius. A mismatch would hold the
    wrong point on the mat; the message gives the offsets that would be right."""
    frame_in_joint = parent.placement * offset
    found = []
    for g in collision.geometryObjects:
        if (
            g.name not in bodies
            or type(g.geometry).__name__ != "Sphere"
            or g.parentJoint != parent.parentJoint
        ):
            continue
        if (
            abs(float(g.geometry.radius) - radius) <= tol
            and np.linalg.norm(g.placement.translation - frame_in_joint.translation) <= tol
        ):
            return
        centre = (parent.placement.inverse() * g.placement).translation
        found.append(
            f"{g.name} (radius {float(g.geometry.radius):.5f}, centre "
            f"offset_xyz = {np.round(centre, 6).tolist()})"
        )
    raise ValueError(
        f"effector {name}: no collision sphere of radius {radius} centred on the "
        f"contact frame; spheres of the foot: {', '.join(found) or 'none'}"
    )


def _contact_bodies(model, collision, e) -> tuple[str, ...]:
    """Geometries below the last joint of the limb: they may touch the mat at a contact."""
    if "contact_bodies" in e:
        return tuple(e["contact_bodies"])
    last = model.getJointId(e["joints"][-1])
    below = {last}
    for j in range(1, model.njoints):
        if model.parents[j] in below:
            below.add(j)
    return tuple(g.name for g in collision.geometryObjects if g.parentJoint in below)


def _convexify(collision):
    """Replace mesh geometries by their convex hulls: distance queries get ~100x cheaper."""

    for go in collision.geometryObjects:
        geom = go.geometry
        if isinstance(geom, coal.BVHModelBase):
            geom.buildConvexHull(True, "Qt")
            go.geometry = geom.convex


def _disable_pairs(model, collision, q_ref, ccfg):
    """Drop pairs listed in the TOML and, by default, pairs touching in the reference posture.

    Convex hulls fill concave parts (a trunk's leg cavities), so neighbours that are apart in
    the meshes can overlap as hulls in every posture: such pairs carry no information.
    """
    names = {g.name: i for i, g in enumerate(collision.geometryObjects)}
    drop = set()
    for a, b in ccfg.get("disabled_pairs", []):
        drop.add(frozenset((names[a], names[b])))
    if ccfg.get("disable_pairs_in_reference", True):
        data = model.createData()
        gdata = pin.GeometryData(collision)
        pin.computeCollisions(model, data, collision, gdata, q_ref, False)
        for k, res in enumerate(gdata.collisionResults):
            if res.isCollision():
                p = collision.collisionPairs[k]
                drop.add(frozenset((p.first, p.second)))
    for pair in drop:
        a, b = sorted(pair)
        collision.removeCollisionPair(pin.CollisionPair(a, b))


def _put_on_ground(model, q, stance):
    """Shift the base vertically so the lowest reference contact point is at z = 0."""
    q = q.copy()
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    zs = []
    for spec in stance:
        zs.extend(spec.contact_points(data.oMf[spec.frame_id])[:, 2])
    q[2] -= min(zs)
    return q
