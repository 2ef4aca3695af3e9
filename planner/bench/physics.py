"""Independent physics check of played moves, frame by frame (bench and tests).

Recomputes from a move record's own frames (`motion.times`, `motion.q`,
`motion.contacts`) and the character model alone, sharing no code with the planner's
equilibrium or validation modules:

- the whole-body COM of each frame by Pinocchio on the recorded q, its acceleration by
  finite differences over the frame times;
- the contacts of each frame where the body actually is: a flat contact's corners from
  forward kinematics of its contact frame, a spherical foot's lowest point (sphere centre
  minus its radius along the mat normal); every contact lies on the flat mat, so its
  friction cone is about world z, linearised with 4 rays like the paper;
- eq. (1) as a force LP solved by scipy (HiGHS): non-negative ray intensities whose
  wrench equals the gravito-inertial wrench m (c'' - g) with its moment c x m (c'' - g)
  (zero angular momentum rate, as in 2PAC); the LP minimises the L1 residual, so an
  infeasible frame reports how far it is (in units of the weight);
- the lowest point of every collision body (penetration into the mat, z = 0), joint
  speeds against the URDF limits, joint accelerations and COM accelerations.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.optimize import linprog

from planner.characters import load_character

GRAVITY = np.array([0.0, 0.0, -9.81])
RESIDUAL_TOL = 1e-6  # weight units: a frame is valid when its LP residual is below this


@dataclass(frozen=True)
class FrameCheck:
    times: np.ndarray
    com: np.ndarray
    com_acc: np.ndarray
    residual: np.ndarray  # force-LP L1 residual per frame / (m g); 0 when valid
    swing: np.ndarray  # bool: a limb of this character is in the air
    penetration: np.ndarray  # deepest body into the mat per frame (m, >= 0)
    joint_speed_ratio: float
    joint_accel: float  # rad/s^2
    com_accel: float  # m/s^2

    @property
    def valid(self) -> np.ndarray:
        return self.residual <= RESIDUAL_TOL


def _rays(mu: float) -> np.ndarray:
    # inner linearisation of the cone |f_t| <= mu f_n about z
    r = np.array([[mu, 0.0, 1.0], [-mu, 0.0, 1.0], [0.0, mu, 1.0], [0.0, -mu, 1.0]])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


@functools.cache
def _foot_sphere(character: str, effector: str):
    """(parent joint, placement in it, radius) of the collision sphere a point foot ends
    in, found once in the collision model; None for other shapes."""
    ch = load_character(character)
    spec = ch.effector(effector)
    joint = ch.model.frames[spec.frame_id].parentJoint
    for g in ch.collision_model.geometryObjects:
        if g.parentJoint == joint and g.name in spec.bodies and type(g.geometry).__name__ == "Sphere":
            return joint, g.placement, float(g.geometry.radius)
    return None


def contact_points(ch, data, effectors) -> tuple[np.ndarray, np.ndarray]:
    """(points (k, 3), friction per point) of the effectors in contact, from FK in `data`."""
    pts, mus = [], []
    for e in effectors:
        spec = ch.effector(e)
        sphere = _foot_sphere(ch.name, e) if spec.kind == "point" else None
        if sphere is not None:
            joint, placement, radius = sphere
            p = (data.oMi[joint] * placement).translation - np.array([0.0, 0.0, radius])
            pts.append(p)
            mus.append(spec.friction)
            continue
        M = data.oMf[spec.frame_id]
        local = np.asarray(spec.local_points, float)
        for p in local:
            pts.append(M.act(p))
            mus.append(spec.friction)
    return np.array(pts).reshape(-1, 3), np.array(mus)


def force_residual(points, mus, com, acc, mass) -> float:
    """Smallest L1 wrench residual (weight units) of eq. (1) with forces in the cones."""
    w = mass * (np.asarray(acc, float) - GRAVITY)  # force the contacts must supply
    wrench = np.concatenate([w, np.cross(com, w)])
    if len(points) == 0:
        return float(np.abs(wrench).sum() / (mass * 9.81))
    cols = []
    for p, mu in zip(points, mus):
        for r in _rays(mu):
            cols.append(np.concatenate([r, np.cross(p, r)]))
    G = np.array(cols).T  # (6, n)
    n = G.shape[1]
    scale = mass * 9.81
    # G l + s+ - s- = wrench / scale, l, s >= 0, min sum s
    A = np.hstack([G, np.eye(6), -np.eye(6)])
    cost = np.concatenate([np.zeros(n), np.ones(12)])
    res = linprog(cost, A_eq=A, b_eq=wrench / scale, bounds=(0, None), method="highs")
    if res.status != 0:
        raise RuntimeError(f"force LP failed: {res.message}")
    return max(float(res.fun), 0.0)


def _accelerations(times, x) -> np.ndarray:
    """Second derivative by finite differences on a (possibly uneven) grid; the ends take
    their neighbour's value. (planner.centroidal.validation has its own: this check shares no code
    with what it checks.)"""
    x = np.asarray(x, float)
    t = np.asarray(times, float)
    out = np.zeros_like(x)
    if len(t) < 3:
        return out
    h1 = (t[1:-1] - t[:-2])[:, None]
    h2 = (t[2:] - t[1:-1])[:, None]
    out[1:-1] = 2.0 * ((x[2:] - x[1:-1]) / h2 - (x[1:-1] - x[:-2]) / h1) / (h1 + h2)
    out[0], out[-1] = out[1], out[-2]
    return out


def _lowest_point(geometry, M: pin.SE3) -> float:
    kind = type(geometry).__name__
    if kind == "Sphere":
        return float(M.translation[2] - geometry.radius)
    if kind in ("Capsule", "Cylinder"):
        axis = M.rotation[:, 2]
        hl = float(geometry.halfLength)
        ends = M.translation[2] + np.array([hl, -hl]) * axis[2]
        if kind == "Capsule":
            return float(ends.min() - geometry.radius)
        # rim of the end discs
        return float(ends.min() - geometry.radius * np.sqrt(max(0.0, 1.0 - axis[2] ** 2)))
    if kind == "Box":
        h = np.asarray(geometry.halfSide, float)
        return float(M.translation[2] - np.abs(M.rotation[2, :]) @ h)
    pts = np.asarray(geometry.points(), float) if hasattr(geometry, "points") else None
    if pts is None or pts.size == 0:
        return np.inf
    return float((pts @ M.rotation.T + M.translation)[:, 2].min())


def check_move(record: Mapping[str, Any], character: str) -> FrameCheck:
    ch = load_character(character)
    model, gmodel = ch.model, ch.collision_model
    data = model.createData()
    times = np.asarray(record["motion"]["times"], float)
    Q = np.asarray(record["motion"]["q"], float)
    active = record["motion"]["contacts"]
    coms = np.empty((len(Q), 3))
    pen = np.zeros(len(Q))
    contacts = []
    for k, q in enumerate(Q):
        coms[k] = pin.centerOfMass(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        contacts.append(contact_points(ch, data, active[k]))
        low = min(
            _lowest_point(g.geometry, data.oMi[g.parentJoint] * g.placement) for g in gmodel.geometryObjects
        )
        pen[k] = max(0.0, -low)
    acc = _accelerations(times, coms)
    residual = np.array([force_residual(p, m, coms[k], acc[k], ch.mass) for k, (p, m) in enumerate(contacts)])
    # a limb in the air: fewer contacts than the move starts or ends with
    most = max(len(active[0]), len(active[-1]))
    swing = np.array([len(a) < most for a in active])
    dq = np.array([pin.difference(model, Q[k], Q[k + 1]) for k in range(len(Q) - 1)])
    dt = np.diff(times)[:, None]
    v = dq / dt
    vmax = np.asarray(model.velocityLimit, float)
    joints = (
        slice(6, model.nv) if model.joints[1].shortname() == "JointModelFreeFlyer" else slice(0, model.nv)
    )
    vj = v[:, joints]
    lim = vmax[joints]
    ratio = float(np.max(np.abs(vj) / lim)) if vj.size else 0.0
    acc_j = np.abs(np.diff(vj, axis=0)) / dt[1:] if len(vj) > 1 else np.zeros((0, 1))
    return FrameCheck(
        times,
        coms,
        acc,
        residual,
        swing,
        pen,
        ratio,
        float(acc_j.max()) if acc_j.size else 0.0,
        float(np.linalg.norm(acc, axis=1).max()),
    )


def summarise(checks: list[FrameCheck]) -> dict:
    """Figures of the issue: frames valid, swing frames valid, moves fully valid, extremes."""
    valid = np.concatenate([c.valid for c in checks]) if checks else np.zeros(0, bool)
    swing = np.concatenate([c.swing for c in checks]) if checks else np.zeros(0, bool)
    return {
        "moves": len(checks),
        "frames": int(valid.size),
        "frames_valid": 100.0 * float(valid.mean()) if valid.size else float("nan"),
        "swing_frames": int(swing.sum()),
        "swing_frames_valid": 100.0 * float(valid[swing].mean()) if swing.any() else float("nan"),
        "moves_fully_valid": (
            100.0 * float(np.mean([c.valid.all() for c in checks])) if checks else float("nan")
        ),
        "max_residual": float(max((c.residual.max() for c in checks), default=0.0)),
        "max_penetration_mm": 1000.0 * float(max((c.penetration.max() for c in checks), default=0.0)),
        "max_joint_speed_ratio": float(max((c.joint_speed_ratio for c in checks), default=0.0)),
        "max_joint_accel": float(max((c.joint_accel for c in checks), default=0.0)),
        "max_com_accel": float(max((c.com_accel for c in checks), default=0.0)),
    }
