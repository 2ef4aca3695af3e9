"""Whole-body inverse kinematics: static target postures and the per-frame differential IK.

Both solve the same small QP, linearised at the current configuration (one Jacobian pass per
iteration), over the velocity `dq` of the base and of the driven joints (the ancestors of the
effectors: grippers and head keep their posture):

    minimise   w_com |J_com dq - e_com|^2 + w_eff |J_eff dq - e_eff|^2
             + |W_post (dq - (q_post - q))|^2 + w_damp |dq_frame|^2
    subject to J_c dq = e_c                          stance contacts (6D surface, 3D point:
                                                     a foot sphere's centre, r above the dot)
               n'(J_a - J_b) dq >= -xi (d - d_s)     every near pair (velocity damper)
               A J_com dq <= b - A com               COM region, when given
               joint position limits, joint velocity limits (per frame), step bounds

Contacts are hard; when the hard problem is infeasible the QP is solved again with slack on
the inequalities (contacts still exact), then, if need be, with contacts as heavy tasks; the
step reports it ("relaxed"), and the callers' final checks decide: never a silent violation.
Faces resting on faces (two thighs, a trunk under a bar) get rows for the extreme vertices
of their contact patch too, since one witness point does not see a tilt coming.

`solve_posture` iterates this (Gauss-Newton with an adaptive trust region): contacts that
start far are tasks until made, the body reaching them avoiding only the mat; then every
contact is exact, the COM target or region applies and self/other clearance is restored;
a second pass ignores the other character on the way when it blocked the first. The result
is checked independently of the solver's bookkeeping (contact points, COM, limits, exact
signed distances). `FrameIK` runs up to a few Newton iterations per animation frame within
the velocity limits of one frame, the first one free, the next ones small corrections.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from planner.centroidal.contacts import Contact, Phase
from planner.centroidal.kinematics import heading_of, heading_rotation
from planner.solvers import INF, solve_qp
from planner.wholebody.collision import (
    KINDS,
    OBSTACLE,
    OTHER,
    SELF,
    CollisionScene,
    QueryResult,
    Workspace,
    body_displacements,
)
from planner.wholebody.settings import (
    BASE_TRUST_SHARE,
    COM_BOX_TOLERANCE,
    FAR_CONTACT,
    FLOOR_BAND,
    FLOOR_REACH,
    JOINT_LIMIT_SLACK,
    LIFT_CLEARANCE,
    LIFT_SHORTFALL,
    MAX_PATCHES,
    MAX_PUSH,
    MAX_SLACKS,
    NEAR_MISS,
    PATCH_BAND,
    PATCH_DEPTH,
    PATCH_DISTANCE,
    PATCH_SPREAD_SQUARED,
    PENETRATION_TOLERANCE,
    POSTURE_COM_TOLERANCE,
    POSTURE_CONTACT_TOLERANCE,
    POSTURE_CONVERGED_SHARE,
    POSTURE_DAMPER,
    POSTURE_DAMPING,
    POSTURE_MAX_ITER,
    POSTURE_PROGRESS,
    POSTURE_PROGRESS_FLOOR,
    POSTURE_STILL,
    REGION_TOLERANCE,
    REPAIR_GAP,
    REPAIR_ITERATIONS,
    RETRY_REACH,
    ROW_TOLERANCE,
    SLOW_PASS_ERROR,
    SLOW_PASS_LAG,
    SLOW_PASS_SHARE,
    SLOW_PASS_START,
    STALL,
    STEP_REGULARISATION,
    TANGENT_SWITCH,
    TIGHT_CLEARANCE,
    TRUST_GROWTH,
    TRUST_MIN,
    TRUST_RADIUS,
    IKSettings,
)


@dataclass(frozen=True)
class EffectorTarget:
    """A placement an effector should track (soft): 6D for surface effectors, 3D for points."""

    effector: str
    placement: pin.SE3


@dataclass(frozen=True)
class PostureResult:
    q: np.ndarray
    ok: bool
    reason: str  # "" when ok, else why the posture was rejected
    com: np.ndarray
    contact_error: float  # m: largest distance of a contact point from its target
    min_distance: float  # m: smallest signed distance (self, mat except contacts, other)
    iterations: int = 0
    distances: dict = field(default_factory=dict)  # per kind: "self", "obstacle", "other"
    seconds: float = 0.0
    # a contact missed by less than NEAR_MISS with a body kept within TIGHT_CLEARANCE of
    # another: the search stopped against that body (a local minimum), not at the limb's reach
    held_back: bool = False


@dataclass(frozen=True, eq=False)
class Floor:
    """A horizontal plane (the mat's top) that the soles of limbs flying near it keep above:
    their collision rows against the mat are exempt there, as a contact's are, so that they
    may meet it at touch-down and leave it at lift-off.

    `spheres`: (frame id, radius) of point feet, whose lowest point is `radius` under the
    frame; `bodies`: (collision body index, (k, 3) vertices in the body's frame)."""

    height: float
    spheres: tuple = ()
    bodies: tuple = ()


@dataclass
class StepResult:
    dq: np.ndarray
    status: str  # "optimal", "relaxed" (soft contacts / slack used) or "failed"


# ---------------------------------------------------------------------------- helpers


def _check_q(model, q, name="q"):
    q = np.asarray(q, dtype=float).ravel()
    if q.shape != (model.nq,):
        raise ValueError(f"{name}: expected {model.nq} values, got {q.size}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return pin.normalize(model, q)


def _region_rows(region):
    """(A, b) of a COM region given as a Polytope (A, b) or an equilibrium Region (A, a)."""
    if region is None:
        return None
    A = np.asarray(region.A, float)
    b = getattr(region, "b", None)
    if b is None:
        b = region.a
    b = np.asarray(b, float).ravel()
    if A.ndim != 2 or A.shape[1] not in (2, 3) or A.shape[0] != b.size:
        raise ValueError("com_polytope: expected A of shape (m, 2) or (m, 3) and b of size m")
    norms = np.linalg.norm(A, axis=1)
    norms[norms == 0] = 1.0
    return A / norms[:, None], b / norms


def contact_frame_target(spec, contact: Contact) -> pin.SE3:
    """Where the effector's contact frame must be for it to make `contact`.

    A surface's frame is the contact's. A spherical foot's frame is the sphere's centre, held
    r above the contact point along the normal: the foot may roll about it, and its lowest
    point stays on the contact whatever the shin's tilt (a point fixed in the foot would
    sink r (1 - cos tilt) into the mat).
    """
    if spec.is_sphere:
        return pin.SE3(contact.rotation, contact.translation + spec.sphere_radius * contact.normal)
    return pin.SE3(contact.rotation, contact.translation)


def contact_error(model, data, spec, contact: Contact) -> float:
    """Largest distance (m) between the effector's contact points and the contact's (for a
    spherical foot: between its centre and the point r above the contact)."""
    M = data.oMf[spec.frame_id]
    # contact_frame_target's translation, without building its SE3 (this runs per held
    # contact on every frame of every pass)
    target = (
        contact.translation + spec.sphere_radius * contact.normal if spec.is_sphere else contact.translation
    )
    if spec.at_origin and contact.at_origin:
        x, y, z = (M.translation - target).tolist()  # what the general case adds to zeros
        return math.sqrt(x * x + y * y + z * z)
    # R p + (t - target) - the contact's rotated p, point by point in floats: on a sole's
    # four corners numpy's per-call cost is most of the time
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = M.rotation.tolist()
    ox, oy, oz = (M.translation - target).tolist()
    worst = 0.0
    for (px, py, pz), (cx, cy, cz) in zip(spec.local_points.tolist(), contact.rotated_points.tolist()):
        dx = r00 * px + r01 * py + r02 * pz - cx + ox
        dy = r10 * px + r11 * py + r12 * pz - cy + oy
        dz = r20 * px + r21 * py + r22 * pz - cz + oz
        worst = max(worst, dx * dx + dy * dy + dz * dz)
    return math.sqrt(worst)


class Kinematics:
    """Linearisation of one character at a configuration, shared by the tasks of a QP."""

    def __init__(self, scene: CollisionScene, ws: Workspace | None = None):
        self.scene = scene
        self.character = scene.character
        self.model = scene.model
        self.ws = ws or scene.workspace()
        self.data = self.ws.data
        model = self.model
        driven = sorted(scene.driven)
        cols = list(range(6))
        lim = []
        for j in driven:
            jm = model.joints[j]
            if j == 1:
                continue
            cols.extend(range(jm.idx_v, jm.idx_v + jm.nv))
            if jm.nq == 1 and jm.nv == 1:
                lim.append((len(cols) - 1, jm.idx_q, jm.idx_v))
        self.cols = np.array(cols, int)  # velocity indices the QP moves
        self.n = len(cols)
        self.lim_x = np.array([a for a, _, _ in lim], int)  # their positions in x
        self.lim_q = np.array([b for _, b, _ in lim], int)
        self.lim_v = np.array([c for _, _, c in lim], int)
        self.lower = model.lowerPositionLimit[self.lim_q]
        self.upper = model.upperPositionLimit[self.lim_q]
        self.vmax = model.velocityLimit[self.lim_v]
        # support[j, c]: whether QP column c moves joint j (it is j or one of its ancestors)
        col_of = {v: i for i, v in enumerate(cols)}
        self.support = np.zeros((model.njoints, self.n))
        for j in range(1, model.njoints):
            k = j
            while k > 0:
                jm = model.joints[k]
                for v in range(jm.idx_v, jm.idx_v + jm.nv):
                    if v in col_of:
                        self.support[j, col_of[v]] = 1.0
                k = int(model.parents[k])
        self.q = None

    def compute(self, q) -> None:
        m, d = self.model, self.data
        self.q = q
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        self.Jcom = pin.jacobianCenterOfMass(m, d, False)[:, self.cols]
        self.com = d.com[0].copy()
        self.scene.update(self.ws)

    def frame_task(self, spec, placement: pin.SE3, full6: bool):
        """(J, e) such that J dq = e moves the frame onto `placement` to first order."""
        m, d = self.model, self.data
        M = d.oMf[spec.frame_id]
        if full6:
            e = pin.log6(M.actInv(placement)).vector
            J = pin.getFrameJacobian(m, d, spec.frame_id, pin.LOCAL)
        else:
            e = placement.translation - M.translation
            J = pin.getFrameJacobian(m, d, spec.frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        return J[:, self.cols], e

    def collision_rows(self, query, safety, safety_other, damper, extra_safety=None, patches: bool = True):
        """(G, h) with G dq <= h for every near pair: -dd/dq dq <= xi (d - d_s).

        One witness point does not linearise a face resting on a face (a trunk under a
        bar, two thighs): any tilt brings a corner closer, yet the witness in the middle
        predicts no change. So the vertices of a convex body that are almost as close as
        its witness, along the normal, get rows too (the extreme ones of that patch).
        """
        near = query.near
        if not near:
            return np.zeros((0, self.n)), np.zeros(0)
        # patches for the closest pairs only, not deep inside each other (there the witness
        # points are not a surface to linearise), so that rows stay few
        patched = (
            {
                id(p)
                for p in sorted(
                    (p for p in near if -PATCH_DEPTH <= p.distance < PATCH_DISTANCE), key=lambda p: p.distance
                )[:MAX_PATCHES]
            }
            if patches
            else set()
        )
        pa, nrm, ja, pb, jb, gap, ds = [], [], [], [], [], [], []
        for p in near:
            d_s = safety_other if p.kind == OTHER else safety
            if extra_safety is not None and p.kind == OBSTACLE and extra_safety.get(p.geom) is not None:
                d_s = max(d_s, extra_safety[p.geom])
            rows = [(p.point, p.distance)]
            if id(p) in patched:
                rows += list(self._patch_points(p))
            for point, distance in rows:
                pa.append(point)
                nrm.append(p.normal)
                ja.append(p.joint)
                pb.append(p.other_point)
                jb.append(p.other_joint)
                gap.append(distance)
                ds.append(d_s)
        # All rows at once from the world-frame joint Jacobians (data.J after
        # computeJointJacobians): a point p on joint j moves with v = v_O + w x p over the
        # columns of j's support, so dd/dq = (n' Jv + (p x n)' Jw) masked by that support.
        # Both sides in one product; a fixed other body (joint -1) takes the universe's
        # support row, which is zero.
        m = len(pa)
        N = np.array(nrm)
        P = np.array(pa + pb)
        NN = np.concatenate([N, N])
        W = np.empty((2 * m, 6))
        W[:, :3] = NN
        W[:, 3] = P[:, 1] * NN[:, 2] - P[:, 2] * NN[:, 1]
        W[:, 4] = P[:, 2] * NN[:, 0] - P[:, 0] * NN[:, 2]
        W[:, 5] = P[:, 0] * NN[:, 1] - P[:, 1] * NN[:, 0]
        joints = np.array(ja + jb)
        joints[m:] = np.maximum(joints[m:], 0)
        R = (W @ self.data.J[:, self.cols]) * self.support[joints]
        rows = R[:m] - R[m:]
        keep = np.any(rows != 0.0, axis=1)
        # out of a penetration at most MAX_PUSH per iteration: a demand the contacts and
        # joint bounds can meet, instead of an infeasible QP
        h = np.maximum(damper * (np.array(gap) - np.array(ds)), -MAX_PUSH)
        if keep.all():
            return -rows, h
        return -rows[keep], h[keep]

    def floor_rows(self, floor: Floor, damper: float):
        """(G, h) with G dq <= h keeping the floor's points above its plane, damped as the
        collision rows are (-dz/dq dq <= xi z): a sphere's lowest point, and per body the
        lowest vertex and the extremes of the vertices within FLOOR_BAND of it."""
        points, joints, gaps = [], [], []
        for fid, radius in floor.spheres:
            p = self.data.oMf[fid].translation
            points.append(p)
            joints.append(self.model.frames[fid].parentJoint)
            gaps.append(float(p[2]) - radius - floor.height)
        poses = self.ws.body_poses
        assert poses is not None  # compute() updated them
        for geom, V in floor.bodies:
            T = poses[geom]
            W = V @ T[:3, :3].T + T[:3, 3]
            z = W[:, 2] - floor.height
            low = int(np.argmin(z))
            if z[low] > FLOOR_REACH:
                continue
            near = np.flatnonzero(z < z[low] + FLOOR_BAND)
            Wn = W[near]
            ends = [Wn[:, 0].argmin(), Wn[:, 0].argmax(), Wn[:, 1].argmin(), Wn[:, 1].argmax()]
            picks = {low, *near[ends].tolist()}
            for i in sorted(picks):
                points.append(W[i])
                joints.append(int(self.scene.parent_joints[geom]))
                gaps.append(float(z[i]))
        if not points:
            return np.zeros((0, self.n)), np.zeros(0)
        # dz/dq of a point p on a joint: collision_rows' n' Jv + (p x n)' Jw with n = z, written
        # out (its product over all six rows gives the same rows to round-off only)
        P = np.array(points)
        J = self.data.J[:, self.cols]
        rows = (J[2] + P[:, 1:2] * J[3] - P[:, 0:1] * J[4]) * self.support[joints]
        return -rows, np.maximum(damper * np.array(gaps), -MAX_PUSH)

    def _patch_points(self, p, band: float = PATCH_BAND):
        """Vertices of p's body within `band` of its closest one along the normal (the
        extremes of that patch along two tangents), with their gaps to the other body's
        tangent plane at its witness point."""
        pts = self.scene.local_points(p.geom)
        if pts is None:
            return ()
        assert self.ws.body_poses is not None  # compute() updated them
        T = self.ws.body_poses[p.geom]
        R, t = T[:3, :3], T[:3, 3]
        n = p.normal
        # in the body's frame: one projection of its vertices, not a transform of them all
        s = pts @ (n @ R)
        s += float((t - p.other_point) @ n)
        close = (s < s.min() + band).nonzero()[0]
        if close.size < 2:
            return ()
        # two tangents: n x e_x (or n x e_y when n is along x), then n x t1
        nx, ny, nz = n.tolist()
        t1 = (0.0, nz, -ny) if abs(nx) < TANGENT_SWITCH else (-nz, 0.0, nx)
        norm = math.sqrt(t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2])
        t1 = (t1[0] / norm, t1[1] / norm, t1[2] / norm)
        t2 = (ny * t1[2] - nz * t1[1], nz * t1[0] - nx * t1[2], nx * t1[1] - ny * t1[0])
        W = pts[close] @ (np.array([t1, t2]) @ R).T  # (k, 2): along t1, t2
        ends = np.concatenate([W.argmax(axis=0), W.argmin(axis=0)])
        picks = sorted(set(close[ends].tolist()))
        V = pts[picks] @ R.T + t
        D = V - p.point
        far = (D * D).sum(axis=1) > PATCH_SPREAD_SQUARED
        return [(V[k], float(s[i])) for k, i in enumerate(picks) if far[k]]


def solve_step(
    kin: Kinematics,
    *,
    contacts=(),
    com_target=None,
    com_rows=None,
    effector_targets=(),
    q_post=None,
    w_post=None,
    settings: IKSettings,
    collision=None,
    lb=None,
    ub=None,
    damping_offset=None,
    far=(),
    com_vertical_share: float = 1.0,
    touching=frozenset(),
) -> StepResult:
    """One linearised QP at kin.q. Returns dq over the full velocity vector (nv).

    `com_vertical_share` weighs the COM task's vertical row (the per-frame IK tracks the
    COM height more loosely than its horizontal position; a posture target keeps it whole).

    Contacts of effectors in `far` are heavy tasks rather than equalities: a hand still
    70 cm from the mat is pulled toward it without loosening the feet, which stay exact.
    Effector targets of the effectors in `touching` (near the mat) weigh w_effector_touch."""
    s = settings
    n = kin.n
    cost = _StepCost(n)
    # stance contacts
    Ec, ec = [], []
    for spec, contact in contacts:
        J, e = kin.frame_task(spec, contact_frame_target(spec, contact), spec.is_surface)
        if spec.name in far:
            cost.add(J, e, s.w_soft_contact)
            continue
        Ec.append(J)
        ec.append(e)
    E = np.vstack(Ec) if Ec else np.zeros((0, n))
    b = np.concatenate(ec) if ec else np.zeros(0)
    if com_target is not None:
        cost.add(
            kin.Jcom,
            np.asarray(com_target, float) - kin.com,
            s.w_com * np.array([1.0, 1.0, com_vertical_share]),
        )
    for spec, placement in effector_targets:
        J, e = kin.frame_task(spec, placement, spec.is_surface)
        w_eff = s.w_effector
        if spec.name in touching and s.w_effector_touch is not None:
            w_eff = s.w_effector_touch
            e = _clamped_position(e, s.touch_step)
        w = (
            w_eff
            if not spec.is_surface
            else w_eff * np.array([1, 1, 1, s.w_rotation, s.w_rotation, s.w_rotation])
        )
        cost.add(J, e, w)
    if q_post is not None:
        diff = pin.difference(kin.model, kin.q, q_post)[kin.cols]
        cost.add_diagonal(diff, w_post)
    if damping_offset is None:
        damping_offset = np.zeros(n)
    cost.add_diagonal(-damping_offset, s.w_damping)
    cost.H[cost.diag] += STEP_REGULARISATION
    C, u = _step_inequalities(kin, collision, com_rows)
    res, status = _solved_or_relaxed(cost.H, cost.g, C, u, E, b, lb, ub, s)
    if res is None:
        return StepResult(np.zeros(kin.model.nv), "failed")
    dq = np.zeros(kin.model.nv)
    dq[kin.cols] = res.x[:n]
    return StepResult(dq, status)


def _clamped_position(e: np.ndarray, longest: float) -> np.ndarray:
    """Task error e with its position part (the first three rows) no longer than `longest`."""
    norm = float(np.linalg.norm(e[:3]))
    if norm <= longest:
        return e
    out = np.array(e, float)
    out[:3] *= longest / norm
    return out


class _StepCost:
    """The QP's cost 1/2 x'Hx + g'x, summed from weighted least-squares tasks J x = e."""

    def __init__(self, n: int):
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self.diag = np.diag_indices(n)

    def add(self, J, e, w) -> None:
        Jw = w * J if np.ndim(w) == 0 else (np.asarray(w)[:, None] * J)
        self.H += J.T @ Jw
        self.g -= Jw.T @ e

    def add_diagonal(self, e, w) -> None:
        # the task `x = e` with weights w: add(np.eye(n), e, w) without the products
        self.H[self.diag] += w
        self.g -= w * e


def _step_inequalities(kin: Kinematics, collision, com_rows):
    """(C, u) of C dq <= u: the collision rows, then the COM region's."""
    n = kin.n
    C_parts, u_parts = [], []
    if collision is not None and collision[0].shape[0]:
        C_parts.append(collision[0])
        u_parts.append(collision[1])
    if com_rows is not None:
        A, bb = com_rows
        A3 = A if A.shape[1] == 3 else np.hstack([A, np.zeros((A.shape[0], 1))])
        C_parts.append(A3 @ kin.Jcom)
        u_parts.append(bb - A3 @ kin.com)
    C = np.vstack(C_parts) if C_parts else np.zeros((0, n))
    u = np.concatenate(u_parts) if u_parts else np.zeros(0)
    return C, u


def _solved_or_relaxed(H, g, C, u, E, b, lb, ub, s: IKSettings):
    """(QP result, "optimal" or "relaxed"), or (None, "failed") when even the relaxed
    problems have no solution.

    First give way on the inequalities (slack on collision and COM-region rows, the
    contacts still exact): a body pushed back out over a few frames is better than a
    sliding foot. Only if that fails too are the contacts made heavy tasks.
    A slack per row while rows are few; beyond that one slack shared by all (the largest
    violation), so that the relaxed problem stays small however many pairs are near (a
    posture search through a tangle of limbs)."""
    res = solve_qp(H, g, C, u, E, b, lb, ub)
    if res.ok:
        return res, "optimal"
    n, rows = H.shape[0], C.shape[0]
    m = rows if rows <= MAX_SLACKS else 1
    lb2 = np.concatenate([np.full(n, -INF) if lb is None else lb, np.zeros(m)])
    ub2 = np.concatenate([np.full(n, INF) if ub is None else ub, np.full(m, INF)])
    H2 = np.zeros((n + m, n + m))
    H2[:n, :n] = H
    H2[n:, n:] = s.w_slack * np.eye(m)
    g2 = np.concatenate([g, np.zeros(m)])
    C2 = np.hstack([C, -np.eye(rows) if m == rows else -np.ones((rows, m))])
    E2 = np.hstack([E, np.zeros((E.shape[0], m))])
    res = solve_qp(H2, g2, C2, u, E2, b, lb2, ub2) if m else res
    if not res.ok:
        H2[:n, :n] = H + s.w_soft_contact * E.T @ E
        g2[:n] = g - s.w_soft_contact * E.T @ b
        res = solve_qp(H2, g2, C2, u, None, None, lb2, ub2)
        if not res.ok:
            return None, "failed"
    return res, "relaxed"


def _braking(a, room):
    """Largest frame displacement D with D + D^2 / (2 a) <= room (see joint_bounds)."""
    return a * (np.sqrt(1.0 + 2.0 * np.maximum(room, 0.0) / a) - 1.0)


def joint_bounds(
    kin: Kinematics,
    q,
    step: float | None,
    limit_margin: float,
    velocity=None,
    offset=None,
    previous=None,
    accel=None,
):
    """Bounds on x: joint limits, and either a trust region `step` or per-frame velocity.

    With `previous` (the last frame's displacement over x) and `accel` (how much a joint's
    displacement may change from one frame to the next, rad), the frame's displacement stays
    within `accel` of the previous one: bounded joint accelerations. Joints then also slow
    down ahead of their limits, so that a limit never demands a stop in one frame."""
    n = kin.n
    lb = np.full(n, -INF)
    ub = np.full(n, INF)
    if step is not None:
        lb[:] = -step
        ub[:] = step
    off = np.zeros(n) if offset is None else offset
    x = kin.lim_x
    if velocity is not None:
        lb[x] = np.maximum(lb[x], -velocity - off[x])
        ub[x] = np.minimum(ub[x], velocity - off[x])
    qj = q[kin.lim_q]
    lo = kin.lower + limit_margin - qj
    hi = kin.upper - limit_margin - qj
    if previous is not None and accel is not None:
        prev = previous[x]
        lb[x] = np.maximum(lb[x], prev - accel - off[x])
        ub[x] = np.minimum(ub[x], prev + accel - off[x])
        # braking distance: after a frame's displacement D, the next ones D - a, D - 2a, ...
        # cover at most D^2 / (2a) before stopping; keep D + D^2 / (2a) within the room
        # left from where the frame started
        lb[x] = np.maximum(lb[x], -_braking(accel, -lo - off[x]) - off[x])
        ub[x] = np.minimum(ub[x], _braking(accel, hi + off[x]) - off[x])
    # the position limits win over the velocity and acceleration bounds
    lb[x] = np.clip(lb[x], lo, np.maximum(hi, lo))
    ub[x] = np.clip(ub[x], lo, np.maximum(hi, lo))
    lb = np.minimum(lb, ub)
    return lb, ub


def posture_weights(kin: Kinematics, settings: IKSettings, keep=(), w_keep: float = 1.0):
    """Per-dof posture weights: base translation free, base rotation toward upright,
    joints toward the reference, the joints of limbs in `keep` held strongly."""
    w = np.full(kin.n, settings.w_posture)
    w[:3] = 0.0
    w[3:6] = settings.w_base_rotation
    if keep:
        model = kin.model
        col_of = {v: i for i, v in enumerate(kin.cols)}
        for e in keep:
            for jn in kin.character.effector(e).joints:
                jm = model.joints[model.getJointId(jn)]
                for v in range(jm.idx_v, jm.idx_v + jm.nv):
                    if v in col_of:
                        w[col_of[v]] = w_keep
    return w


def posture_reference(character, q_base_from, q_joints_from=None) -> np.ndarray:
    """The character's reference posture with the base of `q_base_from` made upright."""
    q = character.q_ref.copy() if q_joints_from is None else np.asarray(q_joints_from, float).copy()
    q[:3] = q_base_from[:3]
    R = pin.Quaternion(q_base_from[3:7]).normalized().toRotationMatrix()
    q[3:7] = pin.Quaternion(heading_rotation(heading_of(R))).coeffs()
    return q


# ---------------------------------------------------------------------------- postures


def solve_posture(
    character_name: str,
    q_init,
    contacts: Phase,
    *,
    com_target=None,
    com_polytope=None,
    obstacles=(),
    other=None,
    free_effectors=(),
    lift=None,
    lift_clearance: float = LIFT_CLEARANCE,
    max_iter: int = POSTURE_MAX_ITER,
    com_tolerance: float = POSTURE_COM_TOLERANCE,
    contact_tolerance: float = POSTURE_CONTACT_TOLERANCE,
    time_budget: float | None = None,
    scene: CollisionScene | None = None,
    give_up_early: bool = True,
) -> PostureResult:
    """A static whole-body posture with every contact of `contacts` satisfied.

    - contacts: the Phase to realise (surface contacts 6D, i.e. flat with the given yaw;
      point contacts 3D);
    - com_target: a world point the COM must reach (within `com_tolerance`), and/or
      com_polytope: a region ({x: A x <= b} with A of 2 (xy) or 3 columns; a
      planner.centroidal.polytopes.Polytope or an equilibrium Region) the COM must lie in;
    - obstacles (the mat), other = (character name, q) or None: the posture keeps clear of
      them and of itself; the bodies of contact effectors may touch support obstacles;
    - free_effectors: effectors without contact whose limb may move freely; the limbs of
      other effectors without contact keep their joints from q_init (a raised limb stays
      raised, Talos's hands stay by its side);
    - lift: an effector without contact that must end at least `lift_clearance` from the
      obstacles (a limb being lifted off the mat); it is free as well;
    - max_iter bounds each Gauss-Newton pass (a second pass runs when the other character
      blocked the first); time_budget (s, None = none) cuts them short, at the price of
      results that depend on the machine's speed;
    - give_up_early: a pass far from its contacts that barely closes on them stops, and a
      first pass that ended far off without meeting the other character gets no second
      (SLOW_PASS_START, RETRY_REACH: measured to cut failed searches only); an offline
      search that must not miss a posture (planner.game.exhaustive) turns it off.

    Returns a PostureResult; `ok` is decided from an independent final check (contact
    points, COM, joint limits, exact signed distances), with the reason when it fails.
    """
    t_start = time.perf_counter()
    if scene is None:
        scene = CollisionScene(character_name, obstacles, other)
    q = _check_q(scene.character.model, q_init, "q_init")
    if not isinstance(contacts, Phase):
        raise TypeError("contacts: expected a planner.centroidal.contacts.Phase")
    pb = _posture_problem(
        scene,
        q,
        contacts,
        com_target,
        com_polytope,
        free_effectors,
        lift,
        lift_clearance,
        max_iter,
        com_tolerance,
        contact_tolerance,
        give_up_early,
    )

    def checked(q_end, iterations):
        return _check_posture(pb, q_end, contacts, iterations, t_start)

    # Iteration counts bound the work; a time budget (off by default) would make the
    # answer depend on the machine's load, and the game must replay identically.
    deadline = math.inf if time_budget is None else t_start + time_budget
    q1, it, met_other = _posture_pass(pb, q, KINDS, deadline)
    result = checked(q1, it)
    if result.ok or scene.other_name is None or time.perf_counter() > deadline:
        return result
    if give_up_early and not met_other and result.contact_error > RETRY_REACH:
        return result  # far from its contacts, and the other character never in the way
    retry = checked(*_searched_again(pb, q, q1, it, met_other, deadline, time_budget))
    return retry if retry.ok else result


def _searched_again(pb: _PostureProblem, q, q1, it: int, met_other: bool, deadline, time_budget):
    """(posture, iterations) of solve_posture's second search, after a first pass from q that
    ended at q1 after `it` iterations.

    The iterations follow a path from q_init, and the other character can stand across
    it (a foot to put beyond its shin). Only the final posture has to be clear of it:
    converge without it, then again with it from there, which pushes out what overlaps.
    A first pass that never came within its margin of the other character was that pass
    without it already: the same rows at every iteration, but for the round-off of coal's
    warm-started distances (which the iterations may amplify into another posture)."""
    q2, it2, _ = _posture_pass(pb, q, (SELF, OBSTACLE), deadline) if met_other else (q1, it, False)
    q3, it3, _ = _posture_pass(pb, q2, KINDS, deadline + (0.0 if time_budget is None else 0.5 * time_budget))
    return q3, it + it2 + it3


@dataclass(frozen=True, eq=False)
class _PostureProblem:
    """What every Gauss-Newton pass of solve_posture works with."""

    scene: CollisionScene
    kin: Kinematics
    settings: IKSettings
    specs: list  # [(effector spec, Contact)] to make
    com_target: np.ndarray | None
    rows: tuple | None  # (A, b): the COM region, or None
    exempt: np.ndarray
    extra: dict | None  # body -> clearance from the mat (a lifted limb's bodies)
    w_post: np.ndarray
    q_post: np.ndarray
    margin: float
    max_iter: int
    com_tolerance: float
    contact_tolerance: float
    give_up_early: bool  # see solve_posture


def _posture_problem(
    scene,
    q,
    contacts: Phase,
    com_target,
    com_polytope,
    free_effectors,
    lift,
    lift_clearance,
    max_iter,
    com_tolerance,
    contact_tolerance,
    give_up_early: bool,
) -> _PostureProblem:
    ch = scene.character
    model = ch.model
    specs = [(ch.effector(c.effector), c) for c in contacts.contacts]
    if com_target is not None:
        com_target = np.asarray(com_target, float).ravel()
        if com_target.shape != (3,) or not np.all(np.isfinite(com_target)):
            raise ValueError("com_target: expected 3 finite numbers")
    free = set(free_effectors)
    if lift is not None:
        ch.effector(lift)
        if lift in contacts.effectors:
            raise ValueError(f"lift: {lift!r} is also in contact")
        free.add(lift)
    for e in free:
        ch.effector(e)
    # Levenberg-Marquardt: damping of the order of the posture weight lets the posture
    # converge in a few steps, yet keeps the steps short near singular limbs (a straight
    # knee on a long stride), where undamped Gauss-Newton steps oscillate.
    settings = replace(IKSettings.for_character(ch), w_damping=POSTURE_DAMPING)
    kin = Kinematics(scene)
    extra = None
    if lift is not None:
        extra = {int(i): lift_clearance for i in scene.body_indices(ch.effector(lift).bodies)}
    keep = [e for e in ch.effector_names if e not in contacts.effectors and e not in free]
    q_post = posture_reference(ch, q, None)
    q_post[7:] = ch.q_ref[7:]
    for e in keep:  # held limbs are regularised toward where they are
        for jn in ch.effector(e).joints:
            jm = model.joints[model.getJointId(jn)]
            q_post[jm.idx_q : jm.idx_q + jm.nq] = q[jm.idx_q : jm.idx_q + jm.nq]
    return _PostureProblem(
        scene,
        kin,
        settings,
        specs,
        com_target,
        _region_rows(com_polytope),
        scene.exempt_mask(contacts.effectors),
        extra,
        posture_weights(kin, settings, keep=keep),
        q_post,
        max(settings.influence, lift_clearance + settings.influence if lift else 0.0),
        max_iter,
        com_tolerance,
        contact_tolerance,
        give_up_early,
    )


def _posture_pass(pb: _PostureProblem, q, kinds, budget_end):
    """(posture, iterations, met_other) of one Gauss-Newton pass from q, clear of the pairs
    of `kinds`: where it converged, else the best configuration it visited; met_other says
    whether a pair with the other character was ever within the margin (had rows)."""
    kin, model = pb.kin, pb.kin.model
    it, best_err, stall, far, converged, met_other = 0, np.inf, 0, None, False, False
    best_visit: list = [np.inf, None]
    radius, made_before = TRUST_RADIUS, None
    errors: list[float] = []  # the contacts' error after each iteration
    for it in range(1, pb.max_iter + 1):  # noqa: B007 - the count is returned after the loop
        kin.compute(q)
        # contacts that start far are tasks until they come within FAR_CONTACT, then
        # equalities for good (a contact once made is never loosened again)
        errs = {sp.name: contact_error(model, kin.data, sp, c) for sp, c in pb.specs}
        if far is None:
            far = {e for e, v in errs.items() if v > FAR_CONTACT}
        far = {e for e in far if errs[e] > FAR_CONTACT}
        # Trust region: shrunk when the made contacts came out worse than the last
        # step predicted (the linearisation was not to be trusted that far), grown
        # back while they hold.
        made = max([v for e, v in errs.items() if e not in far] or [0.0])
        if made_before is not None:
            radius = (
                max(TRUST_MIN, 0.5 * radius)
                if made > max(2.0 * made_before, POSTURE_PROGRESS_FLOOR)
                else min(TRUST_RADIUS, TRUST_GROWTH * radius)
            )
        made_before = made
        step, h, near_other = _posture_step(pb, q, kinds, far, radius)
        met_other |= near_other
        if step.status == "failed":
            break
        q_before = q
        q = pin.integrate(model, q, step.dq)
        err = max([contact_error(model, kin.data, sp, c) for sp, c in pb.specs] or [0.0])
        com_err = 0.0 if pb.com_target is None else float(np.linalg.norm(kin.com - pb.com_target))
        if pb.rows is not None:
            com_err += max(0.0, float(np.max(pb.rows[0] @ kin.com[: pb.rows[0].shape[1]] - pb.rows[1])))
        if not far and err + com_err < best_visit[0]:
            best_visit[:] = [err + com_err, q_before]
        # Errors are measured before the step just taken; after a small unrelaxed step
        # they are smaller still (the linearisation error is second order in the step).
        # The posture regularisation is left unconverged: it only shapes the null space.
        moved = float(np.max(np.abs(step.dq)))
        clear = h.size == 0 or float(h.min()) > -ROW_TOLERANCE  # every pair beyond its d_s
        share = POSTURE_CONVERGED_SHARE
        if (
            err < share * pb.contact_tolerance
            and com_err < share * pb.com_tolerance
            and moved < POSTURE_STILL
            and step.status == "optimal"
            and clear
        ):
            converged = True
            break
        errors.append(err)
        if pb.give_up_early and _closing_slowly(errors):
            break
        # stalled: unreachable from here, stop early
        score = err + com_err
        if score < POSTURE_PROGRESS * best_err:
            best_err, stall = score, 0
        else:
            stall += 1
            if stall >= STALL:
                break
        if time.perf_counter() > budget_end:
            break
    # not converged: the best configuration visited, not wherever the last step went
    if not converged and best_visit[1] is not None:
        return best_visit[1], it, met_other
    return q, it, met_other


def _closing_slowly(errors: list) -> bool:
    """A pass far from its contacts that barely closes on them (see SLOW_PASS_START)."""
    k = len(errors)
    return (
        k > SLOW_PASS_START
        and errors[-1] > SLOW_PASS_ERROR
        and errors[-1] > (1.0 - SLOW_PASS_SHARE) * errors[-1 - SLOW_PASS_LAG]
    )


def _posture_step(pb: _PostureProblem, q, kinds, far: set, radius: float):
    """(step, collision rows' h, whether a pair with the other character had rows) of one
    Gauss-Newton iteration at q (kinematics computed) within the trust region `radius`."""
    kin = pb.kin
    s = pb.settings
    # Only the final posture must be collision-free: while a contact is still far,
    # the body may pass through itself (an arm in front of a thigh) and only the
    # mat is avoided; once every contact is made the damper pushes bodies apart.
    query = pb.scene.query(
        kin.ws,
        pb.margin,
        exempt=pb.exempt,
        kinds=tuple(k for k in kinds if k == OBSTACLE) if far else kinds,
        minimum=False,
    )
    G, h = kin.collision_rows(query, s.safety, s.safety_other, POSTURE_DAMPER, pb.extra, patches=False)
    lb, ub = joint_bounds(kin, q, radius, s.limit_margin)
    lb[3:6] = np.maximum(lb[3:6], -BASE_TRUST_SHARE * radius)
    ub[3:6] = np.minimum(ub[3:6], BASE_TRUST_SHARE * radius)
    # reach the contacts first, then place the COM: a COM region of the final
    # contacts means little while a hand is still in the air
    step = solve_step(
        kin,
        contacts=pb.specs,
        com_target=None if far else pb.com_target,
        com_rows=None if far else pb.rows,
        q_post=pb.q_post,
        w_post=pb.w_post,
        settings=s,
        collision=(G, h),
        lb=lb,
        ub=ub,
        far=far,
    )
    return step, h, any(p.kind == OTHER for p in query.near)


def _check_posture(pb: _PostureProblem, q, contacts, iterations: int, t_start: float) -> PostureResult:
    """The posture at q judged afresh: contact points, COM, joint limits, exact distances."""
    scene, kin, specs, com_target, rows = pb.scene, pb.kin, pb.specs, pb.com_target, pb.rows
    com_tol, contact_tol, exempt, extra = pb.com_tolerance, pb.contact_tolerance, pb.exempt, pb.extra
    model = scene.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    com = pin.centerOfMass(model, data, q).copy()
    errs = {c.effector: contact_error(model, data, sp, c) for sp, c in specs}
    err = max(errs.values(), default=0.0)
    ws = scene.workspace()
    scene.update(ws, q)
    r = scene.query(ws, 0.0, exempt=exempt)
    dist = {k: float(r.minimum[k]) for k in KINDS}
    min_d = min(dist.values())
    reason, held_back = "", False
    if err > contact_tol:
        worst = max(errs, key=lambda e: errs[e])
        reason = f"{worst} cannot reach its contact ({1000 * errs[worst]:.1f} mm off)"
        # a contact missed by millimetres is usually held back by a body kept clear
        tight = [
            (dist[k], r.closest[k]) for k in KINDS if r.closest[k] is not None and dist[k] < TIGHT_CLEARANCE
        ]
        if tight and err < NEAR_MISS:
            d, p = min(tight, key=lambda x: x[0])
            assert p is not None  # only pairs with a closest point are tight
            reason += f", held back by {p.body} against {p.other_body} ({1000 * d:.0f} mm)"
            held_back = True
    elif com_target is not None and np.linalg.norm(com - com_target) > com_tol:
        reason = f"COM cannot reach its target ({1000 * np.linalg.norm(com - com_target):.1f} mm off)"
    elif rows is not None and np.max(rows[0] @ com[: rows[0].shape[1]] - rows[1]) > REGION_TOLERANCE:
        reason = "COM outside its region"
    elif np.any(q[kin.lim_q] < kin.lower - JOINT_LIMIT_SLACK) or np.any(
        q[kin.lim_q] > kin.upper + JOINT_LIMIT_SLACK
    ):
        reason = "joint limits exceeded"
    else:
        for kind, what in ((OTHER, "the other character"), (OBSTACLE, "an obstacle"), (SELF, "itself")):
            if dist[kind] < -PENETRATION_TOLERANCE:
                p = r.closest[kind]
                assert p is not None  # a negative distance has its closest pair
                reason = f"{p.body} collides with {what} ({p.other_body}, {1000 * dist[kind]:.1f} mm)"
                break
    if not reason and extra:
        r2 = scene.query(ws, 0.0, geoms=np.array(sorted(extra)), kinds=(OBSTACLE,))
        lifted = r2.minimum[OBSTACLE]
        need = min(extra.values())
        if lifted < need - LIFT_SHORTFALL:
            reason = f"lifted effector only {1000 * lifted:.0f} mm clear of the mat"
    return PostureResult(
        q=q,
        ok=not reason,
        reason=reason,
        com=com,
        contact_error=err,
        min_distance=min_d,
        iterations=iterations,
        distances=dist,
        seconds=time.perf_counter() - t_start,
        held_back=held_back,
    )


# ---------------------------------------------------------------------------- frames


def _com_box(center, radius: float):
    """Rows (A, b) of A com <= b: the COM within a box inscribed in the sphere of `radius`
    about `center` (where constant velocity would take it, give or take one frame's bounded
    acceleration): an acceleration bound on the norm, not on each axis."""
    A = np.vstack([np.eye(3), -np.eye(3)])
    h = radius / math.sqrt(3.0)
    return A, np.concatenate([center + h, h - center])


def repair_collisions(
    kin: Kinematics,
    q,
    contacts,
    exempt,
    settings: IKSettings,
    gap: float = REPAIR_GAP,
    iterations: int = REPAIR_ITERATIONS,
):
    """q moved as little as it takes for every pair to stand `gap` apart, contacts held:
    the nearest collision-free configuration, for a frame that a filter or a blend pushed
    into a collision."""
    for _ in range(iterations):
        kin.compute(q)
        query = kin.scene.query(kin.ws, settings.influence, exempt=exempt, minimum=True)
        if min(query.minimum.values()) >= 0.0:
            break
        rows = kin.collision_rows(query, gap, gap, 1.0, patches=False)
        lb, ub = joint_bounds(kin, q, settings.correction_step, settings.limit_margin)
        res = solve_step(kin, contacts=contacts, settings=settings, collision=rows, lb=lb, ub=ub)
        if res.status == "failed":
            break
        q = pin.integrate(kin.model, q, res.dq)
    return q


@dataclass
class FrameResult:
    q: np.ndarray
    status: str  # "optimal", "relaxed", "failed"
    iterations: int
    com: np.ndarray
    query: QueryResult  # collision query at the returned q (exact self minimum; see BOUNDED)


# the exact minima of the mat and the other character are left to the caller's record
# (planner.wholebody.motion makes its motion's least ones exact)
BOUNDED = (OBSTACLE, OTHER)


class FrameIK:
    """Differential IK of one character along a motion, one `step` per animation frame.

    Not thread-safe (it owns a Pinocchio workspace): build one per motion.
    """

    def __init__(
        self, scene: CollisionScene, dt: float, settings: IKSettings | None = None, max_newton: int = 3
    ):
        self.scene = scene
        self.dt = float(dt)
        self.settings = settings or IKSettings.for_character(scene.character)
        self.kin = Kinematics(scene)
        self.max_newton = max_newton
        self.iterations = 0
        self.qp_status = {"optimal": 0, "relaxed": 0, "failed": 0}
        self._poses: np.ndarray | None = None  # body poses at the end of the previous frame
        self._reach: np.ndarray | None = None  # how far each body moved during it
        self._last: tuple | None = None  # (q, displacement over x, COM displacement) of it

    def step(
        self,
        q_prev,
        contacts,
        com_ref,
        effector_targets=(),
        q_post=None,
        w_post=None,
        exempt=None,
        query=None,
        touching=frozenset(),
        floor: Floor | None = None,
    ) -> FrameResult:
        """Next frame from q_prev: contacts [(spec, Contact)] held, COM toward com_ref,
        effector_targets [(spec, SE3)] tracked, posture toward q_post (weights w_post).

        Newton iterations stop once the residuals, evaluated at the new configuration, are
        under the tolerances; that evaluation is the linearisation the next frame starts
        from, so it is not wasted. `query`: a collision query already made at q_prev with
        the same exemptions and at least the influence margin (saves the first one).
        `floor`: the plane the soles of the limbs near it keep above (Floor).
        """
        s = self.settings
        kin = self.kin
        model = kin.model
        q = q_prev
        if kin.q is None or not np.array_equal(kin.q, q):
            kin.compute(q)
        status = "optimal"
        offset = np.zeros(kin.n)
        previous, com_step = self._previous(q_prev)
        com_start = kin.com.copy()
        accel, com_box = self._acceleration_bounds(com_start + com_step)
        # Bodies may move this frame about as far as they did in the last one: widen their
        # pairs' margins by that, so a fast limb is constrained before it is
        # within reach of what it would hit.
        reach = None if self._reach is None else self._reach
        k = 0
        for k in range(1, self.max_newton + 1):
            if query is None:
                query = self.scene.query(kin.ws, s.influence, exempt=exempt, minimum=False, reach=reach)
            G, h = self._rows(query, floor)
            lb, ub = self._step_bounds(q, k, offset, previous, accel)
            res = solve_step(
                kin,
                contacts=contacts,
                com_target=com_ref,
                com_rows=com_box,
                effector_targets=effector_targets,
                q_post=q_post,
                w_post=w_post,
                settings=s,
                collision=(G, h),
                lb=lb,
                ub=ub,
                damping_offset=offset,
                com_vertical_share=s.com_vertical_share,
                touching=touching,
            )
            self.qp_status[res.status] += 1
            if res.status == "failed":
                status = "failed"
                break
            if res.status == "relaxed":
                status = "relaxed"
            q = pin.integrate(model, q, res.dq)
            offset = offset + res.dq[kin.cols]
            kin.compute(q)
            # The query at the new configuration serves the next iteration, the caller's
            # figures and the next frame. A pair beyond the influence distance can cross it
            # and penetrate in one step (a fast knee): then iterate, the damper pushes it out.
            query = self.scene.query(kin.ws, s.influence, exempt, minimum=True, reach=reach, bounded=BOUNDED)
            if (
                not self._needs_more(kin, contacts, com_ref, effector_targets, com_box)
                and min(query.minimum.values()) >= 0.0
            ):
                break
        self.iterations += k
        self._remember(q, offset, kin.com - com_start)
        return FrameResult(q, status, k, kin.com, query)

    def _rows(self, query, floor: Floor | None):
        """(G, h) of the iteration's inequalities G dq <= h: the collision rows, and the
        floor's when there is one."""
        s = self.settings
        G, h = self.kin.collision_rows(query, s.safety, s.safety_other, s.damper)
        if floor is None:
            return G, h
        Gf, hf = self.kin.floor_rows(floor, s.damper)
        return np.vstack([G, Gf]), np.concatenate([h, hf])

    def _acceleration_bounds(self, com_expected):
        """(per-joint bound on the change of joint displacement, COM box) of this frame; None
        where the setting is infinite (the bound is off)."""
        s = self.settings
        accel_step = s.max_joint_acceleration * self.dt**2
        accel = accel_step if math.isfinite(accel_step) else None
        com_box = (
            _com_box(com_expected, s.max_com_acceleration * self.dt**2)
            if math.isfinite(s.max_com_acceleration)
            else None
        )
        return accel, com_box

    def _step_bounds(self, q, k: int, offset, previous, accel):
        """Bounds of Newton iteration k's displacement."""
        s, kin = self.settings, self.kin
        # The first iteration moves the frame; the next ones only correct what the
        # linearisation missed. Bounding them keeps them from chasing a changing set of
        # active collision constraints back and forth (which loosens the contacts).
        lb, ub = joint_bounds(
            kin,
            q,
            None if k == 1 else s.correction_step,
            s.limit_margin,
            velocity=s.velocity_share * kin.vmax * self.dt,
            offset=offset,
            previous=previous,
            accel=accel,
        )
        # The base has no velocity limit, and its rotation has the longest lever arms:
        # bound it per iteration so that the linearisation stays faithful.
        lb[3:6] = np.maximum(lb[3:6], -s.base_rotation_step)
        ub[3:6] = np.minimum(ub[3:6], s.base_rotation_step)
        return lb, ub

    def _remember(self, q, offset, com_moved) -> None:
        """What the next frame starts from: this one's displacement and its bodies' reach."""
        self._last = (q, offset, com_moved)
        poses = self.kin.ws.body_poses
        assert poses is not None  # kin.compute updated them
        if self._poses is not None:
            self._reach = body_displacements(self.scene, self._poses, poses)
        self._poses = poses.copy()

    def _previous(self, q_prev):
        """(displacement over x, COM displacement) of the frame that ended at q_prev; at
        rest (zeros) when q_prev is not where the last step ended (a new motion)."""
        if self._last is None or not np.array_equal(self._last[0], q_prev):
            return np.zeros(self.kin.n), np.zeros(3)
        return self._last[1], self._last[2]

    def _needs_more(self, kin, contacts, com_ref, targets, com_box=None) -> bool:
        s = self.settings
        d = kin.data
        for spec, c in contacts:
            if contact_error(kin.model, d, spec, c) > s.contact_tolerance:
                return True
        if com_ref is not None and np.linalg.norm(kin.com - com_ref) > s.frame_com_tolerance:
            return True
        # the COM box is linearised: iterate when the true COM came out of it
        if com_box is not None and np.max(com_box[0] @ kin.com - com_box[1]) > COM_BOX_TOLERANCE:
            return True
        for spec, M in targets:
            if np.linalg.norm(d.oMf[spec.frame_id].translation - M.translation) > s.effector_tolerance:
                return True
        return False
