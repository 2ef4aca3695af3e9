"""Whole-body motion along a COM trajectory and its contact schedule (paper section 7.2).

`generate_motion(request)` runs the per-frame differential IK of planner.wholebody.ik at a fixed rate
(default 50 Hz): the stance contacts of the active phase are held exactly, the COM follows
the reference, each swinging effector follows a swing curve, the posture is regularised
toward an interpolation of the start and goal postures, joint position and velocity limits
hold, and the character keeps clear of the mat (except at contacts), of itself and of the
other player (linearised distances with a velocity damper).

Swing curves: a cubic Bezier path whose first and last legs leave and reach the contact
along the contact normals, raised until the swept effector clears the other player and the
mat, timed by a minimum-jerk law (zero velocity and acceleration at lift-off and
touch-down); the orientation stays that of the start contact during lift-off and that of
the target during touch-down (flat feet, palms down), and is slerped in between.

A motion that passes its checks is then polished: a temporal filter takes the per-frame
IK's zigzag (_smooth, planner.wholebody.smoothing), and the whole-body COM is moved onto its curve
plus the slow part of its tracking error (_follow_com), each eased off wherever it would
break a frame or exceed 90 % of a joint's speed limit. Last, where the finite differences of
the frames still break eq (1) (the zero-moment point off the support) or accelerate the COM
beyond 5 m/s^2, the whole-body COM of the frames around them is moved back over the support
and smoothed by small QPs (_rebalance, planner.centroidal.balance). Then where a joint still
accelerates beyond 40 rad/s^2 (an IK step that set it in motion at once), the frames are
slowed down around it, the path kept, under eq (1), and resampled at the frame rate
(_retime, planner.wholebody.retiming): the motion gets a few hundredths of a second longer.

Root collisions (section 7.2): `generate_with_root_adaptation` moves the transition point
nearest the first root penetration (deeper than 5 cm) along the obstacle normal by the
penetration depth (plus the clearance the IK keeps), rebuilds the COM curve through a
caller-supplied `rebuild`, and repeats
until the root is clear, a point leaves its phase constraints, or the time budget is spent;
it returns the best motion found, marked as such.

The returned `Motion` is plain data: frame times, Pinocchio q vectors (base included), COM
per frame, active contacts per frame, switch times and quality figures recomputed from the
final frames.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import coal
import numpy as np
import pinocchio as pin

from planner.centroidal import balance, trajectory
from planner.centroidal.contacts import Contact, Phase
from planner.centroidal.equilibrium import dynamic_margins, static_margin
from planner.centroidal.settings import ACCELERATION, HORIZONTAL, VERTICAL
from planner.centroidal.trajectory import ComCurve
from planner.characters import load_character
from planner.wholebody import retiming
from planner.wholebody.collision import (
    KINDS,
    OBSTACLE,
    OTHER,
    SELF,
    Coherence,
    CollisionScene,
    Obstacle,
    QueryResult,
    body_displacements,
)
from planner.wholebody.ik import (
    Floor,
    FrameIK,
    IKSettings,
    contact_error,
    contact_frame_target,
    posture_weights,
    repair_collisions,
)
from planner.wholebody.settings import (
    BALANCE_HEIGHT_TOLERANCE,
    BALANCE_TOLERANCE,
    BISECTIONS,
    COM_HEIGHT_TOLERANCE,
    COM_TOLERANCE,
    DRIFT_TOLERANCE,
    FIGURE_MARGIN,
    FOOT_PENETRATION_TOLERANCE,
    JOINT_ACCELERATION,
    JOINT_LIMIT_SLACK,
    LIFT_TIME,
    MAX_REPAIR,
    MAX_SWING_HEIGHT,
    MIN_FLIGHT,
    PENETRATION_TOLERANCE,
    RAISE_STEP,
    REBUILD_KIN_TOLERANCE,
    RETIME_ATTEMPTS,
    RETIME_REPAIR_REACH,
    RETIME_SHARE,
    REUSE_DISTANCE,
    ROOT_ADAPTATION_ROUNDS,
    ROOT_ADAPTATION_SECONDS,
    ROOT_THRESHOLD,
    ROUND_OFF,
    SAME_PLACE,
    SPEED_CAP,
    SWEEP_END_MARGIN,
    SWEEP_END_SHARE,
    SWEEP_HORIZON,
    SWEEP_SAMPLES,
    SWING_CLEARANCE,
    SWING_HEIGHT,
    TINY,
    TOUCH_ZONE,
    TOUCHDOWN_TOLERANCE,
    TURN_START,
)
from planner.wholebody.smoothing import (
    Hold,
    clip_joints,
    eased_off,
    follow_com,
    low_pass,
    movable_columns,
    project_holds,
    smooth_frames,
    spread_corrections,
)

ROOT_COLUMNS = 6  # the free flyer's velocity columns
# s(u) = 10 u^3 - 15 u^4 + 6 u^5: the minimum-jerk law's coefficients
_MIN_JERK = (10.0, -15.0, 6.0)
# a cubic Bezier curve reaches 3/4 of its middle control points' offset at its middle
CUBIC_MIDPOINT_REACH = 0.75
MAT_TOP = 0.0  # m: the mat's top face (planner.wholebody.collision.mat_obstacle)
# Early stop (counted in frames, never timed, so that replays are identical): tracking stops
# at the first frame whose own figures already fail the motion (_fails_now): its QP failed,
# or its COM, a stance contact, a body or a foot sphere is beyond the tolerance _judge
# applies to every tracked frame. Only a motion that passes is smoothed, so such a frame is
# never mended later, and the rest of the curve would only cost time (measured on the bench
# games: a fifth of the frames of failing Talos motions came after that frame).


# ---------------------------------------------------------------------------- request


@dataclass(frozen=True, eq=False)
class ComSamples:
    """A sampled COM reference; velocities (optional) make the interpolation C1."""

    times: np.ndarray
    com: np.ndarray
    velocity: np.ndarray | None = None


@dataclass(frozen=True)
class StancePhase:
    """A contact phase and the time interval [start, end) during which it is active."""

    start: float
    end: float
    phase: Phase


@dataclass(frozen=True, eq=False)
class Swing:
    """An effector in the air between `lift_off` and `touch_down`.

    `start`: its placement at lift-off (a Contact, an SE3, or None to take it from the
    motion at lift-off time); `target`: the Contact it lands on, or None for a lift that
    ends in the air (at the goal posture's placement when the request has one, else
    `swing_height` above the start along its normal).
    """

    effector: str
    lift_off: float
    touch_down: float
    start: Contact | pin.SE3 | None = None
    target: Contact | None = None


@dataclass(frozen=True, eq=False)
class MotionRequest:
    """What to animate. Give either `curve` (a planner.centroidal.trajectory.ComCurve: COM reference,
    phases and switch times, from which stance phases and swings are derived) or `com`
    (a callable t -> com, or t -> (com, velocity), or ComSamples) with `phases` and
    `swings` (and `duration` when `com` is a callable)."""

    character: str
    q_start: np.ndarray
    curve: ComCurve | None = None
    com: Callable | ComSamples | None = None
    phases: Sequence[StancePhase] | None = None
    swings: Sequence[Swing] = ()
    q_goal: np.ndarray | None = None
    rate: float = 50.0
    obstacles: Sequence[Obstacle] = ()
    other: tuple | None = None  # (character name, q) of the other player
    duration: float | None = None
    swing_height: float | None = None  # m; default from the character's [motion] table
    max_newton: int = 4
    stop_early: bool = True  # stop tracking once the motion is bound to fail
    # frames per second of the per-frame IK (see _upsampled); None: the character's
    # [motion] ik_rate, or `rate`
    ik_rate: float | None = None


# ---------------------------------------------------------------------------- output


@dataclass(frozen=True)
class Switch:
    time: float
    effector: str
    kind: str  # "lift" or "touch"


@dataclass(frozen=True, eq=False)
class Motion:
    character: str
    times: np.ndarray  # (N,)
    # (N,) the time of the COM curve and contact schedule each frame was made for: `times`
    # unless the motion was slowed down (see _retime)
    curve_times: np.ndarray
    q: np.ndarray  # (N, nq)
    com: np.ndarray  # (N, 3)
    com_reference: np.ndarray  # (N, 3)
    contacts: tuple  # per frame: effectors in contact
    switches: tuple[Switch, ...]
    quality: dict
    status: str  # "ok", "failed" or "best_effort"
    reason: str  # "" when ok
    seconds: float
    adaptation: dict | None = None  # root-collision adaptation record, when run

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def switch_times(self) -> np.ndarray:
        return np.array([s.time for s in self.switches])


# ---------------------------------------------------------------------------- COM reference


def _com_function(request: MotionRequest):
    """(duration, f) with f(t) -> COM position."""
    if request.curve is not None:
        curve = request.curve
        return float(curve.duration), lambda t: np.asarray(curve.position(t), float)
    com = request.com
    if com is None:
        raise ValueError("MotionRequest: give `curve` or `com`")
    if isinstance(com, ComSamples):
        ts = np.asarray(com.times, float).ravel()
        cs = np.asarray(com.com, float).reshape(-1, 3)
        if ts.size != cs.shape[0] or ts.size < 2 or np.any(np.diff(ts) <= 0):
            raise ValueError("com: times must increase and match the COM samples")
        vs = None if com.velocity is None else np.asarray(com.velocity, float).reshape(-1, 3)
        if vs is not None and vs.shape != cs.shape:
            raise ValueError("com: velocity must have the shape of com")

        def f(t):
            t = min(max(t, ts[0]), ts[-1])
            i = min(max(int(np.searchsorted(ts, t, side="right")) - 1, 0), ts.size - 2)
            h = ts[i + 1] - ts[i]
            u = (t - ts[i]) / h
            if vs is None:
                return (1 - u) * cs[i] + u * cs[i + 1]
            h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
            h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
            return h00 * cs[i] + h10 * h * vs[i] + h01 * cs[i + 1] + h11 * h * vs[i + 1]

        return float(ts[-1] - ts[0]) if request.duration is None else float(request.duration), f
    if callable(com):
        if request.duration is None:
            raise ValueError("duration: required when com is a callable")

        def f(t):
            out = com(t)
            if isinstance(out, tuple):
                out = out[0]
            return np.asarray(out, float).ravel()

        return float(request.duration), f
    raise TypeError("com: expected a callable or ComSamples")


def _schedule_from_curve(curve, duration):
    phases = list(curve.phases)
    switch = [float(s) for s in np.asarray(curve.switch_times).ravel()]
    bounds = [0.0] + switch + [duration]
    stance = [StancePhase(bounds[j], bounds[j + 1], phases[j]) for j in range(len(phases))]
    swings = []
    for j in range(len(phases) - 1):
        before, after = set(phases[j].effectors), set(phases[j + 1].effectors)
        for e in before & after:
            a, b = phases[j].contact(e), phases[j + 1].contact(e)
            if np.linalg.norm(a.translation - b.translation) > SAME_PLACE:
                raise ValueError(f"phases {j} and {j + 1}: {e} moves without leaving the mat")
        for e in sorted(before - after):
            land = next((k for k in range(j + 2, len(phases)) if e in phases[k].effectors), None)
            if land is None:
                # a lift ends the move in the air; when the curve releases the contact only
                # at its end (2PAC breaks contacts late), the lift gets time of its own
                # after it, the COM resting at the curve's end
                end = max(duration, switch[j] + LIFT_TIME)
                swings.append(Swing(e, switch[j], end, phases[j].contact(e), None))
            else:
                swings.append(
                    Swing(e, switch[j], switch[land - 1], phases[j].contact(e), phases[land].contact(e))
                )
        for e in sorted(after - before):
            if not any(e in phases[k].effectors for k in range(j + 1)):
                # first contact of an effector that was free: it flies during phase j
                swings.append(Swing(e, bounds[j], switch[j], None, phases[j + 1].contact(e)))
    return stance, swings


def _validate_schedule(ch, stance, swings, duration):
    if not stance:
        raise ValueError("phases: at least one stance phase is needed")
    for s in stance:
        if not isinstance(s.phase, Phase):
            raise TypeError("phases: each StancePhase needs a planner.centroidal.contacts.Phase")
        for c in s.phase.contacts:
            ch.effector(c.effector)
    for sw in swings:
        ch.effector(sw.effector)
        if not (0.0 <= sw.lift_off <= sw.touch_down <= duration + ROUND_OFF):
            raise ValueError(f"swings: {sw.effector} needs 0 <= lift_off <= touch_down <= duration")


# ---------------------------------------------------------------------------- swing curves


def _min_jerk(u):
    u = min(max(u, 0.0), 1.0)
    a, b, c = _MIN_JERK
    return u * u * u * (a + u * (b + c * u))


def _smoothstep(u):
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass
class SwingCurve:
    """Placement of a swinging effector over [t0, t1] (see the module docstring)."""

    effector: str
    t0: float
    t1: float
    M0: pin.SE3
    M1: pin.SE3
    n0: np.ndarray | None  # lift-off direction (None: starts in the air)
    n1: np.ndarray | None  # touch-down direction (None: ends in the air)
    height: float  # apex of the lift above the contact, m
    lands: bool

    def _points(self):
        k = self.height / CUBIC_MIDPOINT_REACH
        p0, p3 = self.M0.translation, self.M1.translation
        p1 = p0 + (k * self.n0 if self.n0 is not None else (p3 - p0) / 3.0)
        p2 = p3 + (k * self.n1 if self.n1 is not None else (p0 - p3) / 3.0)
        return p0, p1, p2, p3

    def parameter(self, t) -> float:
        return _min_jerk((t - self.t0) / max(self.t1 - self.t0, ROUND_OFF))

    def position_at(self, s) -> np.ndarray:
        p0, p1, p2, p3 = self._points()
        r = 1.0 - s
        return r**3 * p0 + 3 * r * r * s * p1 + 3 * r * s * s * p2 + s**3 * p3

    def placement(self, t) -> pin.SE3:
        s = self.parameter(t)
        p = self.position_at(s)
        # flat at both ends: rotate only in the middle of the path
        w = _smoothstep((s - TURN_START) / (1.0 - 2.0 * TURN_START))
        R0, R1 = self.M0.rotation, self.M1.rotation
        R = R0 @ pin.exp3(w * pin.log3(R0.T @ R1))
        return pin.SE3(R, p)

    def height_at(self, t) -> float:
        """Distance along the normals from the nearer contact (inf when in the air)."""
        s = self.parameter(t)
        p = self.position_at(s)
        h = math.inf
        if self.n0 is not None:
            h = min(h, float(self.n0 @ (p - self.M0.translation)))
        if self.n1 is not None and self.lands:
            h = min(h, float(self.n1 @ (p - self.M1.translation)))
        return h


def _effector_shape(scene: CollisionScene, spec):
    """Bodies rigidly attached to the effector's contact frame, with their offsets."""
    model = scene.model
    fj = model.frames[spec.frame_id].parentJoint
    fplace = model.frames[spec.frame_id].placement
    out = []
    for name in spec.bodies:
        i = scene.geom_index[name]
        if scene.parent_joints[i] != fj:
            continue
        local = scene.bodies.local[i]
        # the body's placement from the contact frame; a sphere around the body's origin
        # bounds it for the broad phase (its capsule ends are in the body frame)
        off = fplace.inverse() * pin.SE3(local[:3, :3], local[:3, 3])
        radius = max(np.linalg.norm(scene.cap_a[i]), np.linalg.norm(scene.cap_b[i])) + scene.cap_r[i]
        out.append((scene.geometries[i], off, radius))
    return out


def _shape_distance(shape, M, groups) -> float:
    """Smallest distance of the effector's rigid bodies placed at M to the fixed bodies."""
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    best = math.inf
    for geom, off, radius in shape:
        Mb = M * off
        c = Mb.translation
        for group, keep in groups:
            gaps = np.linalg.norm(np.clip(c, group.lo, group.hi) - c, axis=1) - radius
            for k in np.flatnonzero(keep & (gaps <= SWEEP_HORIZON)).tolist():
                if gaps[k] > best:
                    continue
                res.clear()
                best = min(best, coal.distance(geom, Mb, group.geometries[k], group.placements[k], req, res))
    return best


def _is_clear(
    scene: CollisionScene, shape, curve: SwingCurve, clearance: float, samples: int = SWEEP_SAMPLES
) -> bool:
    """Whether the effector's rigid bodies, swept along the curve, keep `clearance` from the
    other character and from obstacles that are not supports (the mat is cleared by the
    lift along the normal). Near either end the requirement is capped by the clearance the
    contact itself has: a dot next to the other player's foot is still reachable."""
    groups = [
        (scene.fixed_other, np.ones(len(scene.fixed_other.names), bool)),
        (scene.fixed_obstacles, ~scene.fixed_obstacles.support),
    ]
    if not any(keep.any() for _, keep in groups):
        return True
    ends = (_shape_distance(shape, curve.M0, groups), _shape_distance(shape, curve.M1, groups))
    for s in np.linspace(SWEEP_END_SHARE, 1.0 - SWEEP_END_SHARE, samples):
        t = curve.t0 + (curve.t1 - curve.t0) * _inverse_min_jerk(s)
        need = min(clearance, ends[0 if s < 0.5 else 1] - SWEEP_END_MARGIN)
        if _shape_distance(shape, curve.placement(t), groups) < need:
            return False
    return True


def _inverse_min_jerk(s):
    lo, hi = 0.0, 1.0
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        if _min_jerk(mid) < s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------- generator


@dataclass
class _Settings:
    smoothing: float  # s: standard deviation of the temporal filter (0: off)
    com_follow: float  # s: see _follow_com (0: off)
    speed_cap: float  # share of the URDF speed limits the polished frames keep to
    joint_acceleration: float  # rad/s^2 the retimed frames keep to (see _retime; 0: off)
    rebalance: bool  # see _rebalance
    ik_stride: int  # playback frames per frame of the per-frame IK (see _upsampled)
    swing_height: float
    clearance: float
    touch_zone: float
    max_height: float


def _motion_settings(ch, request) -> _Settings:
    cfg = ch.config.get("motion", {})
    h = (
        request.swing_height
        if request.swing_height is not None
        else float(cfg.get("swing_height", SWING_HEIGHT))
    )
    return _Settings(
        smoothing=float(cfg.get("smoothing", 0.0)),
        com_follow=float(cfg.get("com_follow", 0.0)),
        speed_cap=float(cfg.get("speed_cap", SPEED_CAP)),
        joint_acceleration=float(cfg.get("joint_acceleration", JOINT_ACCELERATION)),
        rebalance=bool(cfg.get("rebalance", True)),
        ik_stride=max(1, int(round(request.rate / _ik_rate(ch, request)))),
        swing_height=h,
        clearance=float(cfg.get("swing_clearance", SWING_CLEARANCE)),
        touch_zone=float(cfg.get("touch_zone", TOUCH_ZONE)),
        max_height=float(cfg.get("max_swing_height", MAX_SWING_HEIGHT)),
    )


def _ik_rate(ch, request) -> float:
    if request.ik_rate is not None:
        return float(request.ik_rate)
    return float(ch.config.get("motion", {}).get("ik_rate", request.rate))


def slowed(request: MotionRequest, curve, factor: float) -> MotionRequest:
    """The request for `curve`, the move's COM curve at 1/factor of its pace: the per-frame
    IK at 1/factor of its rate too, each of its frames then as far along the motion as at
    the full pace (half the frames of a twice slower motion, the same tracking)."""
    ch = load_character(request.character)
    return dataclasses.replace(request, curve=curve, ik_rate=_ik_rate(ch, request) / factor)


def _se3_of(x, spec=None) -> pin.SE3:
    """The contact frame's placement for a Contact (a foot sphere's centre, r above the
    contact point: swinging it lifts the whole sphere along the normal), or an SE3."""
    if isinstance(x, Contact):
        if spec is not None:
            return contact_frame_target(spec, x)
        return pin.SE3(np.asarray(x.rotation, float), np.asarray(x.translation, float))
    return pin.SE3(x)


@dataclass(frozen=True)
class _Soles:
    """What of each effector may rest on the mat: a foot sphere (its lowest point is the
    sphere's, `radius` below its centre frame) or the vertices of its collision bodies,
    stacked for all effectors (one product per frame)."""

    spheres: tuple  # (name, frame id, radius)
    names: tuple  # the other effectors
    vertices: np.ndarray  # (N, 3) in their bodies' frames
    bodies: np.ndarray  # (N,) the body of each vertex
    starts: np.ndarray  # first vertex of each of `names`
    # per frame, one row of each body's pose per run of its vertices (stacked together),
    # against the vertices' coordinates as rows: three products of length N, where the
    # per-vertex gather and einsum took 47 us of a Talos frame's figures
    run_bodies: np.ndarray  # (B,) the body of each run
    run_lengths: np.ndarray  # (B,) its number of vertices
    columns: np.ndarray  # (3, N) the vertices, transposed


def _soles(scene: CollisionScene) -> _Soles:
    """The effectors' soles; bodies without vertices (capsules) are left out."""
    spheres, names, starts = [], [], []
    verts: list[np.ndarray] = []
    bodies: list[np.ndarray] = []
    for n, sp in scene.character.effectors.items():
        if sp.is_sphere:
            spheres.append((n, sp.frame_id, sp.sphere_radius))
            continue
        found = [
            (int(i), P)
            for i in scene.body_indices(sp.bodies)
            if (P := scene.local_points(int(i))) is not None
        ]
        if not found:
            continue
        names.append(n)
        starts.append(sum(len(v) for v in verts))
        for i, P in found:
            verts.append(P)
            bodies.append(np.full(len(P), i))
    return _Soles(
        tuple(spheres),
        tuple(names),
        np.vstack(verts) if verts else np.zeros((0, 3)),
        np.concatenate(bodies) if bodies else np.zeros(0, int),
        np.array(starts, int),
        np.array([int(b[0]) for b in bodies], int),
        np.array([len(b) for b in bodies], int),
        np.ascontiguousarray(np.vstack(verts).T) if verts else np.zeros((3, 0)),
    )


_NONE = np.zeros(0, int)
NO_SOLES = _Soles((), (), np.zeros((0, 3)), _NONE, _NONE, _NONE, _NONE, np.zeros((3, 0)))


class _Floors:
    """The ik.Floor of each set of limbs near the mat, built once per motion from the
    effectors' soles (none without a mat to stand on: NO_SOLES)."""

    def __init__(self, soles: _Soles):
        self._soles = soles
        self._made: dict = {}

    def get(self, effectors) -> Floor | None:
        soles = self._soles
        if not effectors or soles is NO_SOLES:
            return None
        key = frozenset(effectors)
        if key not in self._made:
            spheres = tuple((fid, r) for n, fid, r in sorted(soles.spheres) if n in key)
            ends = np.append(soles.starts[1:], len(soles.vertices))
            bodies = []
            for n, a, b in sorted(zip(soles.names, soles.starts, ends)):
                if n in key:
                    V, B = soles.vertices[a:b], soles.bodies[a:b]
                    bodies += [(int(i), V[B == i]) for i in dict.fromkeys(B.tolist())]
            self._made[key] = Floor(MAT_TOP, spheres, tuple(bodies))
        return self._made[key]


def _sole_heights(data, poses, soles: _Soles) -> dict:
    """Height of each effector's lowest point above the mat plane (m, < 0: in the mat).
    The collision checks exempt contact bodies near the mat; this is what sees a sphere
    sinking in as the shin tilts, or a lifting foot pressed into the mat."""
    out = {n: float(data.oMf[fid].translation[2] - r - MAT_TOP) for n, fid, r in soles.spheres}
    if soles.names:
        r = np.repeat(poses[soles.run_bodies, 2, :].T, soles.run_lengths, axis=1)
        v = soles.columns
        z = v[0] * r[0] + v[1] * r[1] + v[2] * r[2] + r[3]
        out.update(zip(soles.names, (np.minimum.reduceat(z, soles.starts) - MAT_TOP).tolist()))
    return out


@dataclass(frozen=True)
class _FrameFigures:
    """What the quality figures need of one frame."""

    com: np.ndarray
    dist_self: float
    dist_mat: float  # every obstacle, the mat included
    dist_other: float
    closest_obstacle: str
    drift: float  # m: largest distance of a held contact from its target
    soles: dict  # effectors' lowest points above the mat (see _sole_heights)
    limit_margin: float  # rad: closest approach to a joint limit
    poses: np.ndarray  # the collision bodies' poses (n, 4, 4)
    # dist_mat / dist_other exact, or lower bounds (at least the query's margin where no pair
    # is under it, or a reused frame's): _exact_clearances makes the motion's least ones exact
    exact_mat: bool = True
    exact_other: bool = True
    exact_self: bool = True  # False: reused from a frame nearby (see _frame_figures)
    # the collision query's bounds the figures came from (or a nearby frame's, when reused):
    # the next query at a configuration near this one starts from them (_frame_figures)
    coherence: Coherence | None = None

    @property
    def min_distance(self) -> float:
        return min(self.dist_self, self.dist_mat, self.dist_other)


def _figures(kin, query, contacts, soles) -> _FrameFigures:
    """Figures of the frame at kin.q (computed), from a collision query made there."""
    model, data = kin.model, kin.data
    qj = kin.q[kin.lim_q]
    if query is None:  # distances to be filled in by the caller
        mins, closest = {SELF: math.inf, OBSTACLE: math.inf, OTHER: math.inf}, None
        exact = dict.fromkeys((OBSTACLE, OTHER), True)
    else:
        mins, exact = query.minimum, query.exact
        closest = query.closest.get(OBSTACLE) if mins[OBSTACLE] < math.inf else None
    return _FrameFigures(
        com=kin.com.copy(),
        dist_self=float(mins[SELF]),
        dist_mat=float(mins[OBSTACLE]),
        dist_other=float(mins[OTHER]),
        closest_obstacle=closest.other_body if closest is not None else "",
        drift=max([contact_error(model, data, sp, c) for sp, c in contacts] or [0.0]),
        soles=_sole_heights(data, kin.ws.body_poses, soles),
        limit_margin=float(np.min(np.minimum(qj - kin.lower, kin.upper - qj))) if qj.size else math.inf,
        poses=kin.ws.body_poses.copy(),
        exact_mat=exact[OBSTACLE],
        exact_other=exact[OTHER],
        coherence=None if query is None else kin.ws.coherence(),
    )


def _landing(swings, in_contact, t, touchdown: dict) -> list:
    """The swings whose effector is held for the first time at this frame (the schedule
    alone decides, not the configuration)."""
    return [
        sw
        for sw in swings
        if sw.target is not None
        and sw.effector in in_contact
        and sw.touch_down <= t + TINY
        and (sw.effector, sw.touch_down) not in touchdown
    ]


def _record_touchdowns(kin, swings, in_contact, t, touchdown: dict) -> None:
    """Placement error and tilt of each swing's effector at the first frame it is held."""
    specs = kin.scene.character.effectors
    for sw in _landing(swings, in_contact, t, touchdown):
        key = (sw.effector, sw.touch_down)
        sp = specs[sw.effector]
        M = kin.data.oMf[sp.frame_id]
        tilt = (
            0.0
            if not sp.is_surface
            else math.acos(min(1.0, max(-1.0, float(M.rotation[:, 2] @ sw.target.rotation[:, 2]))))
        )
        touchdown[key] = (contact_error(kin.model, kin.data, sp, sw.target), tilt)


def _limb_columns(ch) -> dict:
    """Velocity columns of each effector's own joints (its TOML `joints`)."""
    m = ch.model
    return {n: tuple(m.joints[m.getJointId(j)].idx_v for j in sp.joints) for n, sp in ch.effectors.items()}


def _hold(spec, contact: Contact, columns) -> Hold:
    return Hold(spec.frame_id, contact_frame_target(spec, contact), spec.is_surface, columns[spec.name])


@dataclass(frozen=True)
class _FrameContext:
    """What each tracked frame held and exempted, to evaluate other configurations there."""

    times: np.ndarray
    holds: list
    contacts: list
    exempts: list
    active: list  # effectors in contact per frame (sorted tuples)
    swings: Sequence[Swing]
    soles: _Soles


def _frame_figures(scene, kin, q, frames: _FrameContext, k: int, near=None, strict: bool = False, seed=None):
    """Figures of frame k at q. Given `near`, the figures of a configuration nearby, its
    distances serve, lowered by how far the bodies moved (distance is 1-Lipschitz in each
    body's displacement), instead of a new collision query: where the bodies all moved
    less than REUSE_DISTANCE, or wherever the lowered distances all stay above the query's
    margin (no pair can be within it: what a query would find, but for the self distance,
    then a bound that _exact_clearances makes exact for the record). `strict`: not where
    those bounds would make a collision (a frame is then judged as the exact distances
    would judge it). A new query starts from the bounds of `seed` (default `near`), a
    configuration near q: a polished frame is nearer its tracked frame than the frame the
    pass looked at before it, so fewer pairs are in doubt (measured on Talos's polishing
    passes: 10.6 pairs evaluated per query, 0.1 of them under the margin)."""
    kin.compute(q)
    lowered = None
    if near is not None:
        moved = float(body_displacements(scene, near.poses, kin.ws.body_poses).max())
        lowered = (near.dist_self - 2.0 * moved, near.dist_mat - moved, near.dist_other - moved)
        clear = min(lowered) >= FIGURE_MARGIN
        if not clear and near.coherence is not None:
            # the nearby frame's pairs, each lowered by its own bodies' motion
            pairs = scene.lowered_bounds(near.coherence, kin.ws.body_poses, frames.exempts[k])
            if pairs is not None and min(pairs.values()) >= FIGURE_MARGIN:
                lowered, clear = (pairs[SELF], pairs[OBSTACLE], pairs[OTHER]), True
        # a strict reuse of a nearby frame takes exact distances only, so that its bounds
        # stay within 2 REUSE_DISTANCE
        if clear or (moved < REUSE_DISTANCE and (near.exact_self or not strict)):
            f = _figures(kin, None, frames.contacts[k], frames.soles)
            f = _lowered(f, near, lowered, coherence=near.coherence, dist_self=lowered[0], exact_self=False)
            if clear or not (strict and f.min_distance < -PENETRATION_TOLERANCE):
                return f
    seed = near if seed is None else seed
    if seed is not None and seed.coherence is not None:
        kin.ws.resume(seed.coherence)
    # the mat and the other player kept beyond the margin by the nearby frame's bounds: the
    # query asks about the body itself alone (a third of a Talos query's cost is theirs)
    fixed_clear = lowered is not None and min(lowered[1:]) >= FIGURE_MARGIN
    kinds = (SELF,) if fixed_clear else KINDS
    query = scene.query(
        kin.ws, FIGURE_MARGIN, exempt=frames.exempts[k], kinds=kinds, minimum=True, bounded=BOUNDED
    )
    f = _figures(kin, query, frames.contacts[k], frames.soles)
    if not fixed_clear:
        return f
    assert lowered is not None and near is not None  # fixed_clear says so
    return _lowered(f, near, lowered)


def _lowered(f: _FrameFigures, near: _FrameFigures, lowered, **more) -> _FrameFigures:
    """f with the mat's and the other player's distances those of `near` lowered by the
    motion (`lowered`: self, mat, other), bounds (and the fields in `more`)."""
    return dataclasses.replace(
        f,
        dist_mat=lowered[1],
        dist_other=lowered[2],
        closest_obstacle=near.closest_obstacle,
        exact_mat=False,
        exact_other=False,
        **more,
    )


# Kinds whose per-frame minimum distance may be a lower bound: no frame is judged by them
# above the influence distance, and the record's figures are made exact at the end
# (_exact_clearances). The other character and the mat are most often out of reach, where
# an exact minimum costs a few calls of its own every frame.
BOUNDED = (OBSTACLE, OTHER)


def _exact_clearances(scene, figures, exempts) -> dict:
    """The record's least distances to the mat and to the other character (and the nearest
    obstacle's name), exact: the frames whose lower bound is under the least exact distance
    are searched at once (CollisionScene.least_distance)."""
    out: dict = {}
    for kind, attr, flag, key in (
        (OBSTACLE, "dist_mat", "exact_mat", "min_distance_mat"),
        (OTHER, "dist_other", "exact_other", "min_distance_other"),
    ):
        known = min((f for f in figures if getattr(f, flag)), key=lambda f: getattr(f, attr), default=None)
        best = getattr(known, attr) if known is not None else math.inf
        name = known.closest_obstacle if known is not None else ""
        loose = [k for k, f in enumerate(figures) if not getattr(f, flag) and getattr(f, attr) < best]
        if loose:
            d, _, p = scene.least_distance(
                kind, [figures[k].poses for k in loose], [exempts[k] for k in loose], best
            )
            if p is not None:
                best, name = d, p.other_body
        out[key] = float(best)
        if kind == OBSTACLE:
            out["closest_obstacle"] = name
    out["min_distance_self"] = _exact_self(scene, figures)
    return out


def _exact_self(scene, figures) -> float:
    """The least self distance over frames with these figures, exact: the frames whose
    bound is under the least exact one are queried, lowest bound first, until the bounds
    pass it (a frame that reused a nearby frame's distances holds only a bound)."""
    best = min((f.dist_self for f in figures if f.exact_self), default=math.inf)
    loose = sorted((f.dist_self, k) for k, f in enumerate(figures) if not f.exact_self and f.dist_self < best)
    if not loose:
        return float(best)
    ws = scene.workspace()
    for lower, k in loose:
        if lower >= best:
            break
        # from the bounds the frame's figures came with (its own query's, or those of the
        # frame nearby it reused): the frames are searched in order of their bounds, not of
        # time, so that the last query's would leave more pairs in doubt
        if figures[k].coherence is not None:
            ws.resume(figures[k].coherence)
        ws.body_poses = figures[k].poses
        best = min(best, float(scene.query(ws, FIGURE_MARGIN, kinds=(SELF,)).minimum[SELF]))
    return float(best)


def _worse(smoothed: _FrameFigures, raw: _FrameFigures) -> bool:
    """A frame the filter broke: a collision, a drifting contact or a sunk foot that the
    tracked frame did not have."""

    def faults(f):
        sunk = min(f.soles.values(), default=0.0) < -FOOT_PENETRATION_TOLERANCE
        return (f.min_distance < -PENETRATION_TOLERANCE, f.drift > DRIFT_TOLERANCE, sunk)

    return any(s and not r for s, r in zip(faults(smoothed), faults(raw)))


def _collided(smoothed: _FrameFigures, raw: _FrameFigures) -> bool:
    """A collision the filter made (one the tracked frame did not have)."""
    return smoothed.min_distance < -PENETRATION_TOLERANCE and _worse(smoothed, raw)


def _repaired(scene, kin, settings, S, raw_figures, frames: _FrameContext, sigma: float):
    """S with every frame the filter pushed into a collision pushed back out by the least
    motion, the neighbours of those frames carried along (spread_corrections), and the
    figures of every frame."""
    figures = [_frame_figures(scene, kin, q, frames, k, raw_figures[k]) for k, q in enumerate(S)]
    collided = np.array([_collided(f, r) for f, r in zip(figures, raw_figures)])
    if not collided.any():
        return S, figures
    D = np.zeros((len(S), kin.model.nv))
    for k in np.flatnonzero(collided):
        q = repair_collisions(kin, S[k], frames.contacts[k], frames.exempts[k], settings)
        D[k] = pin.difference(kin.model, S[k], q)
    # a correction this large would be a jerk of its own: leave such frames broken (the
    # filter is then eased off around them)
    collided &= np.max(np.abs(D), axis=1) <= MAX_REPAIR
    D[~collided] = 0.0
    D = spread_corrections(D, collided, max(1, int(np.ceil(2.0 * sigma))))
    S = S.copy()
    data = kin.model.createData()
    for k in np.flatnonzero(np.any(D != 0.0, axis=1)):
        q = pin.integrate(kin.model, S[k], D[k])
        S[k] = (
            q if collided[k] else clip_joints(kin.model, project_holds(kin.model, data, q, frames.holds[k]))
        )
        f = _frame_figures(scene, kin, S[k], frames, int(k))
        if _collided(f, raw_figures[k]):
            S[k] = repair_collisions(kin, S[k], frames.contacts[k], frames.exempts[k], settings)
            f = _frame_figures(scene, kin, S[k], frames, int(k))
        figures[k] = f
    return S, figures


def _touchdowns(kin, Q, frames: _FrameContext) -> dict:
    """_record_touchdowns over frames Q, the kinematics computed only where one lands."""
    touchdown: dict = {}
    for k, t in enumerate(frames.times):
        in_contact = set(frames.active[k])
        if _landing(frames.swings, in_contact, t, touchdown):
            kin.compute(Q[k])
            _record_touchdowns(kin, frames.swings, in_contact, t, touchdown)
    return touchdown


def _smooth(scene, kin, settings, Q, raw_figures, frames: _FrameContext, sigma: float, speed_cap: float):
    """The tracked frames Q smoothed over time (planner.wholebody.smoothing). A smoothed frame in a
    collision its tracked frame did not have (a hand sweeping past a thigh: the average of
    points on an arc cuts the corner) is pushed back out (_repaired); where the filter
    still breaks a frame, or makes a joint faster than `speed_cap` of its limit (or than the
    tracked frames, if faster), it is eased off there
    and the motion keeps its tracked frames, reached gradually. Returns (frames, their
    figures, touchdowns)."""
    dt = float(frames.times[1] - frames.times[0])
    cap = max(speed_cap, float(_speed_ratios(kin, Q, dt).max()))
    share, broken_all, ramp = np.ones(len(Q)), np.zeros(len(Q), bool), sigma
    for _ in range(4):
        S = smooth_frames(kin.model, Q, frames.holds, sigma, share=share)
        S, figures = _repaired(scene, kin, settings, S, raw_figures, frames, sigma)
        broken = np.array([_worse(f, r) for f, r in zip(figures, raw_figures)])
        if not broken.any():
            # Where the filter is eased off over a chattering stretch, its ramp adds speed
            # of its own: a longer ramp, or the tracked frames, rather than a motion
            # faster than the IK's speed cap
            speed = _speed_ratios(kin, S, dt)
            if speed.max() <= cap + ROUND_OFF:
                return S, figures, _touchdowns(kin, S, frames)
            broken = np.concatenate([speed, [0.0]]) > cap + ROUND_OFF
            broken[1:] |= broken[:-1].copy()
            ramp *= 2.0
        broken_all |= broken
        share = eased_off(broken_all, ramp)
    return Q, raw_figures, _touchdowns(kin, Q, frames)


@functools.cache
def _mobility(character: str) -> np.ndarray:
    """How freely _follow_com moves each velocity column: in proportion to the square of
    its speed limit (a slow joint takes little of a correction, so none nears its cap), the
    root as a median joint, and nothing off the chains from the root to the effectors."""
    ch = load_character(character)
    model = ch.model
    v = np.asarray(model.velocityLimit, float).copy()
    root = model.joints[1].nv if model.joints[1].shortname() == "JointModelFreeFlyer" else 0
    v[:root] = np.median(v[root:])
    chains = movable_columns(model, [sp.frame_id for sp in ch.effectors.values()])
    out = (v / v.max()) ** 2 * chains
    out.flags.writeable = False
    return out


def _flying(frames: _FrameContext, k: int, specs) -> list:
    """Frame ids of the effectors in flight at frame k (between lift-off and touch-down)."""
    t = frames.times[k]
    return [
        specs[sw.effector].frame_id
        for sw in frames.swings
        if sw.effector not in frames.active[k]
        and sw.lift_off <= t
        and (sw.target is None or t < sw.touch_down)
    ]


def _follow_com(
    scene, kin, settings, Q, raw_figures, frames: _FrameContext, R, sigma: float, speed_cap: float
):
    """Frames Q whose whole-body COM follows the COM curve R plus the low-passed part of
    their tracking error (standard deviation `sigma` frames).

    The per-frame IK tracks the curve within its tolerance, but its error changes from one
    frame to the next by a millimetre or so, which is metres per second squared of COM
    acceleration at 50 Hz: enough to move the zero-moment point of a standing humanoid by
    ten centimetres, out of its support, on frames deep inside the static region (measured
    on the bench games: the invalid frames of 20 moves in 150, 1.5 to 35 m/s^2). The slow
    part of the error is kept (it is where the IK's limits and clearances put the body);
    the rest is removed by moving each frame's joints along the COM Jacobian, the stance
    contacts and the limbs in flight held. Where that breaks a frame (a collision, a
    drifting contact, a sunk foot) or exceeds `speed_cap` (as _smooth), it is eased off
    there, as the temporal filter is. Returns (frames, their figures, touchdowns)."""
    model = kin.model
    data = model.createData()
    n = len(Q)
    dt = float(frames.times[1] - frames.times[0])
    C = np.array([f.com for f in raw_figures])
    targets = R + low_pass(C - R, sigma)
    mobility = _mobility(scene.character.name)
    specs = scene.character.effectors
    cap = max(speed_cap, float(_speed_ratios(kin, Q, dt).max()))
    share, broken_all = np.ones(n), np.zeros(n, bool)
    for _ in range(3):
        S = Q.copy()
        for k in range(1, n - 1):
            if share[k] > 0.0:
                goal = C[k] + share[k] * (targets[k] - C[k])
                S[k] = clip_joints(
                    model,
                    follow_com(model, data, Q[k], goal, frames.holds[k], _flying(frames, k, specs), mobility),
                )
        figures = [_frame_figures(scene, kin, q, frames, k, raw_figures[k]) for k, q in enumerate(S)]
        broken = np.array([_worse(f, r) for f, r in zip(figures, raw_figures)])
        fast = np.concatenate([_speed_ratios(kin, S, dt), [0.0]]) > cap + ROUND_OFF
        fast[1:] |= fast[:-1].copy()
        broken |= fast
        if not broken.any():
            return S, figures, _touchdowns(kin, S, frames)
        broken_all |= broken
        share = eased_off(broken_all, sigma)
    return Q, raw_figures, _touchdowns(kin, Q, frames)


def _supports(frames: _FrameContext) -> list:
    """planner.centroidal.balance supports of each frame's held contacts (None: no area)."""
    out: list = []
    # the frames of one stance phase hold the same contacts: one hull per contact set
    seen: dict = {}
    for contacts in frames.contacts:
        if not contacts:
            out.append(None)
            continue
        key = tuple(id(c) for _, c in contacts)
        if key not in seen:
            points = np.vstack([c.points for _, c in contacts])
            seen[key] = balance.support_of(points, min(sp.friction for sp, _ in contacts))
        out.append(seen[key])
    return out


def _rebalance(scene, kin, settings, Q, raw_figures, frames: _FrameContext, R, speed_cap: float):
    """Frames Q whose whole-body COM is moved back over the support where the finite
    differences of the frames break eq (1), and smoothed where they accelerate it beyond
    planner.centroidal.settings.ACCELERATION, each moved frame's joints carried
    along the COM Jacobian as in _follow_com. Each stretch of moved frames is kept only if
    it breaks no frame, keeps to `speed_cap` and leaves fewer frames at fault and none
    that was not (else it keeps the frames it had). Returns (frames, their figures,
    touchdowns)."""
    dt = float(frames.times[1] - frames.times[0])
    C = np.array([f.com for f in raw_figures])
    supports = _supports(frames)
    goal = balance.rebalanced_com(C, dt, supports, R, BALANCE_TOLERANCE, BALANCE_HEIGHT_TOLERANCE)
    if goal is None:
        return Q, raw_figures, _touchdowns(kin, Q, frames)
    cap = max(speed_cap, float(_speed_ratios(kin, Q, dt).max()))
    S, figures = Q.copy(), list(raw_figures)
    faulty = balance.faults(C, dt, supports)
    data = kin.model.createData()
    moved = np.flatnonzero(np.any(np.abs(goal - C) > ROUND_OFF, axis=1))
    for stretch in runs(moved):
        trial = _moved_stretch(scene, kin, settings, data, S, figures, frames, goal, stretch)
        if trial is None:
            continue
        T, figs = trial
        lo, hi = max(stretch[0] - 1, 0), min(stretch[-1] + 2, len(Q))
        if _speed_ratios(kin, T[lo:hi], dt).max() > cap + ROUND_OFF:
            continue
        after = balance.faults(np.array([f.com for f in figs]), dt, supports)
        if np.any(after & ~faulty) or after.sum() >= faulty.sum():
            continue
        S, figures, faulty = T, figs, after
    return S, figures, _touchdowns(kin, S, frames)


def runs(indices: np.ndarray) -> list[np.ndarray]:
    """The runs of consecutive integers of sorted `indices`; none when there are none
    (np.split would give one empty run: a rebalanced COM within round-off of the frames
    moves none of them, and a stretch needs a first frame)."""
    if indices.size == 0:
        return []
    return np.split(indices, np.flatnonzero(np.diff(indices) > 1) + 1)


def _moved_stretch(scene, kin, settings, data, S, figures, frames: _FrameContext, goal, stretch):
    """(frames, figures) with the frames of `stretch` moved so that their COM is at `goal`
    (`data`: a Pinocchio workspace for it), or None when that breaks one of them (a
    collision, a drifting contact, a sunk foot)."""
    model = kin.model
    mobility = _mobility(scene.character.name)
    specs = scene.character.effectors
    T, figs = S.copy(), list(figures)
    for k in stretch:
        T[k] = clip_joints(
            model,
            follow_com(model, data, S[k], goal[k], frames.holds[k], _flying(frames, k, specs), mobility),
        )
        figs[k] = _frame_figures(scene, kin, T[k], frames, k, figures[k])
        if _worse(figs[k], figures[k]):
            return None
    return T, figs


def _joint_differences(model, Q) -> np.ndarray:
    """Differences of the actuated joints (the root's columns left out) between
    consecutive frames."""
    V = np.array([pin.difference(model, Q[k], Q[k + 1]) for k in range(len(Q) - 1)])
    return V[:, ROOT_COLUMNS:]


@dataclass(frozen=True)
class _Retimed:
    """A motion's frames under a new time law (see _retime)."""

    Q: np.ndarray
    figures: list
    frames: _FrameContext
    R: np.ndarray
    times: np.ndarray  # the new frames'
    clock: Callable  # old time -> new time
    curve_times: np.ndarray  # per new frame, the COM curve's time it was made for


def _retime(
    scene,
    kin,
    settings,
    Q,
    figures,
    frames: _FrameContext,
    curve_times,
    reference,
    limit: float,
    speed_cap: float,
) -> _Retimed | None:
    """The frames slowed down where their joints accelerate beyond `limit` (rad/s^2;
    planner.wholebody.retiming), resampled at the frame rate, or None when no frame does or no
    slower time law helps (new frames as _resampled_frames makes them).
    `curve_times`: the COM curve's time of each frame, `reference`: the COM curve (a function
    of its time)."""
    dt = float(frames.times[1] - frames.times[0])
    C = np.array([f.com for f in figures])
    D, supports = _joint_differences(kin.model, Q), _supports(frames)
    if retiming.peak_acceleration(D, dt) <= limit:
        return None
    target = limit * RETIME_SHARE
    for _ in range(RETIME_ATTEMPTS):
        y = retiming.segment_rates(D, C, dt, supports, target, (HORIZONTAL, VERTICAL))
        if y is None:
            return None
        T = retiming.frame_times(retiming.whole_frames(y), dt)
        times = np.linspace(0.0, T[-1], max(2, int(math.ceil(T[-1] / dt - ROUND_OFF)) + 1))
        seg = np.clip(np.searchsorted(T, times, side="right") - 1, 0, len(Q) - 2)
        u = np.clip((times - T[seg]) / (T[seg + 1] - T[seg]), 0.0, 1.0)
        keep = _on_frames(T, times, seg)
        src = [int(j) if j >= 0 else _source_frame(frames, int(k), float(w)) for j, k, w in zip(keep, seg, u)]
        S = _resampled(kin, Q, T, seg, u, [frames.holds[k] for k in src], speed_cap, keep)
        # the interpolation overshoots the LP's accelerations where a segment is slowed
        # most (by up to a quarter, measured): aim lower there
        peak = retiming.peak_acceleration(_joint_differences(kin.model, S), times[1] - times[0])
        if peak <= limit:
            break
        target *= RETIME_SHARE * limit / peak
    S, figs, new = _resampled_frames(scene, kin, settings, Q, figures, frames, times, seg, u, S, src, keep)
    ct = curve_times[seg] + u * (curve_times[seg + 1] - curve_times[seg])
    R2 = np.array([reference(t) for t in ct])

    def clock(t):
        return float(np.interp(t, frames.times, T))

    swings = [
        dataclasses.replace(sw, lift_off=clock(sw.lift_off), touch_down=clock(sw.touch_down))
        for sw in frames.swings
    ]
    return _Retimed(S, figs, dataclasses.replace(new, swings=swings), R2, times, clock, ct)


def _upsampled(
    scene,
    kin,
    settings,
    Q,
    figures,
    frames: _FrameContext,
    curve_times,
    reference,
    stride: int,
    speed_cap: float,
) -> _Retimed:
    """The tracked frames with `stride - 1` frames inserted in every interval (cubic
    Hermite, as the retiming resamples), the tracked ones kept as they are: the per-frame IK
    runs at 1/stride of the playback rate, the frames played at the full rate."""
    T = np.asarray(frames.times, float)
    times = np.linspace(0.0, T[-1], (len(T) - 1) * stride + 1)
    idx = np.arange(len(times))
    seg = np.minimum(idx // stride, len(Q) - 2)
    u = (idx - seg * stride) / stride
    keep = np.where(idx % stride == 0, idx // stride, -1)
    src = [int(j) if j >= 0 else _source_frame(frames, int(k), float(w)) for j, k, w in zip(keep, seg, u)]
    S = _resampled(kin, Q, T, seg, u, [frames.holds[k] for k in src], speed_cap, keep)
    S, figs, new = _resampled_frames(scene, kin, settings, Q, figures, frames, times, seg, u, S, src, keep)
    ct = curve_times[seg] + u * (curve_times[seg + 1] - curve_times[seg])
    R = np.array([reference(t) for t in ct])
    return _Retimed(S, figs, new, R, times, lambda t: float(t), ct)


def _resampled_frames(
    scene, kin, settings, Q, figures, frames: _FrameContext, times, seg, u, S, src, keep=None
):
    """(S, figures, context) of the frames S resampled at `times` between frames Q (frame m
    u[m] of the way through segment seg[m]), each taking the contacts of its frame `src[m]`
    (_source_frame: a foot lifting or landing between two frames is in the air). A new frame in a
    collision its source frame did not have is pushed out of it, its neighbours carried
    along (_spread_repairs). `keep` (per new frame): the frame it is, unchanged, whose
    figures are reused, or -1."""
    if keep is None:
        keep = np.full(len(times), -1)
    new = _FrameContext(
        times,
        [frames.holds[k] for k in src],
        [frames.contacts[k] for k in src],
        [frames.exempts[k] for k in src],
        [frames.active[k] for k in src],
        frames.swings,
        frames.soles,
    )
    figs, data = [], kin.model.createData()
    repairs = np.zeros((len(S), kin.model.nv))
    for m, q in enumerate(S):
        if keep[m] >= 0:
            figs.append(figures[keep[m]])
            continue
        # the source frame's distances serve where the new one barely moved from it,
        # unless as bounds they would fail it (then the exact ones judge)
        f = _frame_figures(scene, kin, q, new, m, figures[src[m]], strict=True)
        if f.drift > DRIFT_TOLERANCE >= figures[src[m]].drift or _collided(f, figures[src[m]]):
            # the cubic overshoots a joint limit the frames lean on (an arm stretched to
            # the mat: the clipped joint cannot hold the contact), or bulges into a body
            # the frames pass close to: the chord between the frames may not
            q = clip_joints(
                kin.model,
                project_holds(
                    kin.model,
                    data,
                    pin.interpolate(kin.model, Q[seg[m]], Q[seg[m] + 1], u[m]),
                    new.holds[m],
                    iterations=8,
                ),
            )
            S[m] = q
            f = _frame_figures(scene, kin, q, new, m)
        if _collided(f, figures[src[m]]):
            q = repair_collisions(kin, q, new.contacts[m], new.exempts[m], settings)
            # the repair holds contacts to first order only: a millimetre off, measured
            repaired = clip_joints(kin.model, project_holds(kin.model, data, q, new.holds[m], iterations=8))
            repairs[m] = pin.difference(kin.model, S[m], repaired)
            S[m] = repaired
            f = _frame_figures(scene, kin, S[m], new, m)
        figs.append(f)
    S, figs = _spread_repairs(scene, kin, settings, S, figs, new, repairs)
    return S, figs, new


def _spread_repairs(scene, kin, settings, S, figures, frames: _FrameContext, repairs):
    """(S, figures) with the correction (`repairs`, per frame, 0 where none) of each frame
    pushed out of a collision carried over to its RETIME_REPAIR_REACH neighbours on either
    side (spread_corrections), unless that makes a neighbour worse (_worse). Alone, a
    repaired frame jumps away from its neighbours, a jolt of its own: measured on a bench
    move, a 4 mrad repair moved the COM 2 mm, 10 m/s^2 of COM acceleration that threw the
    zero-moment point 45 cm out of the support, and _kept_retime rejected the retimed
    motion for it (the move kept its 97 rad/s^2 jolt)."""
    repaired = np.any(repairs != 0.0, axis=1)
    if not repaired.any():
        return S, figures
    D = spread_corrections(repairs, repaired, RETIME_REPAIR_REACH)
    S, figures, data = S.copy(), list(figures), kin.model.createData()
    for k in np.flatnonzero(np.any(D != 0.0, axis=1) & ~repaired):
        q = pin.integrate(kin.model, S[k], D[k])
        q = clip_joints(kin.model, project_holds(kin.model, data, q, frames.holds[k], iterations=8))
        f = _frame_figures(scene, kin, q, frames, int(k))
        if not _worse(f, figures[k]):
            S[k], figures[k] = q, f
    return S, figures


def _resampled(kin, Q, T, seg, u, holds, speed_cap: float, keep=None) -> np.ndarray:
    """Configurations between frames Q (at times T) by cubic Hermite interpolation in each
    segment's tangent space (the frames' velocities continuous: piecewise-linear
    interpolation would alias the frames' velocity steps into accelerations that come and
    go with the phase of the samples), joints clipped to their limits and held contacts
    projected back. The cubic runs faster than its chord mid-segment where the neighbouring
    segments are slower (by up to half as much again): a segment where that passes
    `speed_cap` of the joints' limits (and its chord's speed) takes the chord. `keep` (per
    new frame, or None): the frame of Q it is, unchanged, or -1."""
    model = kin.model
    D = np.array([pin.difference(model, Q[k], Q[k + 1]) for k in range(len(Q) - 1)])
    H = np.diff(T)
    V = D / H[:, None]
    M = np.vstack([V[:1], (H[1:, None] * V[:-1] + H[:-1, None] * V[1:]) / (H[1:] + H[:-1])[:, None], V[-1:]])
    data = model.createData()
    out = np.empty((len(seg), model.nq))
    kept = np.zeros(len(seg), bool) if keep is None else np.asarray(keep) >= 0
    if kept.any():
        out[kept] = Q[np.asarray(keep)[kept]]
    for m, (k, w) in enumerate(zip(seg, u)):
        if kept[m]:
            continue
        h10, h01, h11 = w * (1 - w) ** 2, w * w * (3 - 2 * w), w * w * (w - 1)
        delta = h10 * H[k] * M[k] + h01 * D[k] + h11 * H[k] * M[k + 1]
        q = clip_joints(model, pin.integrate(model, Q[k], delta))
        out[m] = clip_joints(model, project_holds(model, data, q, holds[m], iterations=8))
    if len(out) < 2:
        return out
    dt = (T[-1] - T[0]) / (len(out) - 1)
    chord = np.max(np.abs(V[:, kin.cols][:, kin.lim_x]) / kin.vmax, axis=1)
    over = (
        _speed_ratios(kin, out, dt)
        > np.maximum(speed_cap, np.maximum(chord[seg[:-1]], chord[seg[1:]])) + ROUND_OFF
    )
    fast = np.zeros(len(Q) - 1, bool)
    fast[seg[:-1][over]] = fast[seg[1:][over]] = True
    for m in np.flatnonzero(fast[seg] & ~kept).tolist():
        q = clip_joints(model, pin.interpolate(model, Q[seg[m]], Q[seg[m] + 1], float(u[m])))
        out[m] = clip_joints(model, project_holds(model, data, q, holds[m], iterations=8))
    return out


def _kept_retime(
    scene,
    kin,
    settings,
    Q,
    figures,
    frames: _FrameContext,
    curve_times,
    reference,
    tracked: _Tracked,
    counts: dict,
    limit: float,
    speed_cap: float,
) -> tuple[_Retimed, dict] | None:
    """(_retime's frames, their quality figures) when they pass the motion's checks, lower
    its peak joint acceleration, keep to the speed cap and leave no more frames out of
    balance (planner.centroidal.balance) than it had; else None."""
    retimed = _retime(scene, kin, settings, Q, figures, frames, curve_times, reference, limit, speed_cap)
    if retimed is None:
        return None
    dt, dt2 = frames.times[1] - frames.times[0], retimed.times[1] - retimed.times[0]
    before = balance.faults(np.array([f.com for f in figures]), dt, _supports(frames)).sum()
    after = balance.faults(np.array([f.com for f in retimed.figures]), dt2, _supports(retimed.frames)).sum()
    if after > before:
        # the resampled frames' COM accelerations are the LP's to within a few hundredths
        # of m/s^2, a few millimetres of zero-moment point: the rebalancing pass's to mend
        S, figs, _ = _rebalance(
            scene, kin, settings, retimed.Q, retimed.figures, retimed.frames, retimed.R, speed_cap
        )
        # the pass reuses distances as lower bounds; the record's figures are exact
        for m in np.flatnonzero(np.any(S != retimed.Q, axis=1)):
            figs[m] = _frame_figures(scene, kin, S[m], retimed.frames, int(m))
        retimed = dataclasses.replace(retimed, Q=S, figures=figs)
        after = balance.faults(np.array([f.com for f in figs]), dt2, _supports(retimed.frames)).sum()
    peak = retiming.peak_acceleration(_joint_differences(kin.model, Q), dt)
    if after > before or retiming.peak_acceleration(_joint_differences(kin.model, retimed.Q), dt2) >= peak:
        return None
    # a frame pushed out of a collision moves faster than its neighbours: within the cap
    # (or the frames' own speed) as every other pass
    cap = max(speed_cap, float(_speed_ratios(kin, Q, dt).max()))
    if float(_speed_ratios(kin, retimed.Q, dt2).max()) > cap + ROUND_OFF:
        return None
    touchdown = _touchdowns(kin, retimed.Q, retimed.frames)
    duration = retimed.clock(tracked.duration)
    new_tracked = _Tracked(retimed.times, duration, retimed.frames.swings, list(retimed.frames.active), None)
    quality, reason = _assess(
        new_tracked, retimed.figures, retimed.R, touchdown, {**counts, "frames": len(retimed.times)}
    )
    return None if reason else (retimed, quality)


def _on_frames(T, times, seg) -> np.ndarray:
    """Per new frame (at `times`, in segment seg of frames at times T): the old frame it
    falls on (to round-off), or -1 (see retiming.whole_frames)."""
    keep = np.full(len(times), -1)
    start, end = np.abs(times - T[seg]) < ROUND_OFF, np.abs(T[seg + 1] - times) < ROUND_OFF
    keep[end] = seg[end] + 1
    keep[start] = seg[start]
    return keep


def _source_frame(frames: _FrameContext, k: int, w: float) -> int:
    """Frame k or k+1, whichever a configuration w of the way from k to k+1 takes its
    contacts from."""
    a, b = len(frames.active[k]), len(frames.active[k + 1])
    if a != b:
        return k if a < b else k + 1
    return k if w < 0.5 else k + 1


def _speed_ratios(kin, Q, dt: float) -> np.ndarray:
    """Peak joint speed from each frame to the next, as a share of the URDF limits."""
    V = np.array([pin.difference(kin.model, Q[k], Q[k + 1]) for k in range(len(Q) - 1)])
    return np.max(np.abs(V[:, kin.cols][:, kin.lim_x]) / (kin.vmax * dt), axis=1)


@dataclass(frozen=True)
class _Tracked:
    """How far a motion was tracked, for its assessment."""

    times: np.ndarray
    duration: float
    swings: Sequence[Swing]
    active: list  # effectors in contact per frame
    stopped: int | None  # frame tracking stopped at, if it stopped early


def _clearances(figures) -> dict:
    """The quality figures of the least distances to the other character and the obstacles
    over frames with these figures (lower bounds until _exact_clearances)."""
    closest = min(figures, key=lambda f: f.dist_mat)
    return {
        "min_distance_other": float(min(f.dist_other for f in figures)),
        "min_distance_mat": float(closest.dist_mat),  # every obstacle, the mat included
        "closest_obstacle": closest.closest_obstacle,
    }


def _assess(tracked: _Tracked, figures, R, touchdown: dict, counts: dict) -> tuple[dict, str]:
    """(quality figures, reason the motion fails or "") of frames with these figures."""
    C = np.array([f.com for f in figures])
    err = np.linalg.norm((C - R)[:, :2], axis=1)
    dmin = np.array([f.min_distance for f in figures])
    colliding = int(np.sum(dmin < -PENETRATION_TOLERANCE))
    foot_depth, swing_clear = _sole_figures([f.soles for f in figures], tracked.active)
    quality = {
        "max_com_error": float(err.max()),
        "mean_com_error": float(err.mean()),
        "max_com_height_error": float(np.abs(C[:, 2] - R[:, 2]).max()),
        "max_stance_drift": float(max(f.drift for f in figures)),
        **_clearances(figures),
        "min_distance_self": float(min(f.dist_self for f in figures)),
        "joint_limit_margin": float(min(f.limit_margin for f in figures)),
        "collisions": colliding,
        "any_collision": colliding > 0,
        "max_foot_penetration": foot_depth,  # soles (feet, hands) below the mat plane, m
        "min_swing_foot_clearance": swing_clear,  # lifted soles, lift-off/touch-down frames aside
        "touchdown_error": float(max((v[0] for v in touchdown.values()), default=0.0)),
        "touchdown_tilt": float(max((v[1] for v in touchdown.values()), default=0.0)),
        **counts,
    }
    swings, duration = tracked.swings, tracked.duration
    short = [
        sw.effector for sw in swings if sw.target is not None and sw.touch_down - sw.lift_off < MIN_FLIGHT
    ]
    if short:
        return quality, f"{', '.join(short)} has no time to reach its contact (under {MIN_FLIGHT:.1f} s)"
    if tracked.stopped is not None:
        # swings after the stop never had the chance to land: judge what was tracked
        return quality, (
            _judge(quality) or "tracking failed"
        ) + f" (tracking stopped at {tracked.times[-1]:.2f} s of {duration:.2f} s)"
    missing = [
        sw.effector
        for sw in swings
        if sw.target is not None
        and sw.touch_down <= duration + ROUND_OFF
        and not any(key[0] == sw.effector and key[1] == sw.touch_down for key in touchdown)
    ]
    return quality, _judge(quality, missing)


def generate_motion(request: MotionRequest, scene: CollisionScene | None = None) -> Motion:
    """Animate `request` (see MotionRequest); never raises on a plan that cannot be tracked:
    the Motion's status and quality figures say how well it was.

    A motion tracked at a fraction of the frame rate ([motion] ik_rate) whose frames in
    between come out faster than the speed cap or with the whole-body COM accelerating
    beyond planner.centroidal.settings.ACCELERATION (the interpolation takes the tracked frames'
    millimetres of COM jitter at the full rate's finite differences) is tracked again at
    the full rate."""
    t_start = time.perf_counter()
    if scene is None:
        scene = CollisionScene(request.character, request.obstacles, request.other)
    motion = _generate(request, scene)
    opts = _motion_settings(scene.character, request)
    if motion.ok and opts.ik_stride > 1 and _rough(scene.character, motion, opts.speed_cap):
        motion = _generate(dataclasses.replace(request, ik_rate=request.rate), scene)
    return dataclasses.replace(motion, seconds=time.perf_counter() - t_start)


def _rough(ch, motion: Motion, speed_cap: float) -> bool:
    """Frames faster than `speed_cap` of the joints' limits, or a whole-body COM
    accelerating beyond planner.centroidal.settings.ACCELERATION (finite differences)."""
    model, Q, t = ch.model, np.asarray(motion.q), np.asarray(motion.times)
    if len(Q) < 3:
        return False
    h = np.diff(t)
    V = _joint_differences(model, Q)
    limit = model.velocityLimit[ROOT_COLUMNS:]
    fast = np.max(np.abs(V) / h[:, None] / np.where(limit > 0, limit, np.inf)) > speed_cap + ROUND_OFF
    C = np.asarray(motion.com)
    acc = np.diff(np.diff(C, axis=0) / h[:, None], axis=0) / (0.5 * (h[1:] + h[:-1]))[:, None]
    return bool(fast or np.max(np.linalg.norm(acc, axis=1)) > ACCELERATION)


@dataclass(frozen=True)
class _Plan:
    """What a request asks for, checked: the start and goal, the COM reference and the
    contact schedule."""

    q0: np.ndarray
    q_goal: np.ndarray | None
    duration: float
    com_at: Callable  # time -> COM reference
    stance: list  # StancePhase per stretch of the schedule
    swings: list  # Swing per effector moved

    def posture_at(self, model, t: float) -> np.ndarray:
        """The posture reference at time t: the start eased into the goal, when there is one."""
        if self.q_goal is None:
            return self.q0
        return pin.interpolate(model, self.q0, self.q_goal, _smoothstep(t / self.duration))


def _plan_of(request: MotionRequest, ch) -> _Plan:
    """The request's configurations, COM reference and schedule, or ValueError naming the
    field that is wrong."""
    model = ch.model
    if not (np.isfinite(request.rate) and request.rate > 0):
        raise ValueError(f"rate: must be a positive number of frames per second, got {request.rate!r}")
    q0 = np.asarray(request.q_start, float).ravel()
    if q0.shape != (model.nq,) or not np.all(np.isfinite(q0)):
        raise ValueError(f"q_start: expected {model.nq} finite values for {ch.name}")
    q0 = pin.normalize(model, q0)
    q_goal = None
    if request.q_goal is not None:
        q_goal = np.asarray(request.q_goal, float).ravel()
        if q_goal.shape != (model.nq,) or not np.all(np.isfinite(q_goal)):
            raise ValueError(f"q_goal: expected {model.nq} finite values for {ch.name}")
        q_goal = pin.normalize(model, q_goal)
    duration, com_at = _com_function(request)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: must be positive, got {duration!r}")
    if request.curve is not None:
        stance, swings = _schedule_from_curve(request.curve, duration)
        duration = max([duration] + [sw.touch_down for sw in swings])
        stance[-1] = StancePhase(stance[-1].start, duration, stance[-1].phase)
    else:
        if request.phases is None:
            raise ValueError("phases: required when the COM reference is not a ComCurve")
        stance, swings = list(request.phases), list(request.swings)
    _validate_schedule(ch, stance, swings, duration)
    return _Plan(q0, q_goal, duration, com_at, stance, swings)


class _Limbs:
    """Per motion: the swing curves of the limbs in flight (built when each lifts off) and
    the posture weights per set of free limbs."""

    def __init__(self, scene, kin, settings: IKSettings, plan: _Plan, opts: _Settings):
        self.scene, self.kin, self.settings, self.opts = scene, kin, settings, opts
        self.swings = plan.swings
        self.specs = scene.character.effectors
        self.goal_data = None  # goal placements of effectors that end in the air
        if plan.q_goal is not None:
            self.goal_data = kin.model.createData()
            pin.framesForwardKinematics(kin.model, self.goal_data, plan.q_goal)
        self.curves: dict[int, SwingCurve] = {}
        self.shapes: dict = {}
        self.weights: dict = {}

    def targets(self, t, in_contact):
        """([(spec, placement)] of the effectors flying at t, those of them near the mat)."""
        targets, near_mat = [], set()
        for i, sw in enumerate(self.swings):
            if sw.effector in in_contact or t < sw.lift_off:
                continue
            if i not in self.curves:
                self.curves[i] = _make_swing(self.scene, self.kin, sw, self.opts, self.goal_data, self.shapes)
            cv = self.curves[i]
            if t >= sw.touch_down and sw.target is not None:
                continue  # landed; the next phase holds it
            targets.append((self.specs[sw.effector], cv.placement(min(t, cv.t1))))
            if cv.height_at(min(t, cv.t1)) < self.opts.touch_zone:
                near_mat.add(sw.effector)
        return targets, near_mat

    def posture_weights(self, free):
        # Limbs neither in contact nor swinging to a contact are held toward the posture
        # reference: with the bare regularisation the COM task, which costs nothing to move
        # a light limb, flings a free arm overhead to shift the COM by a few millimetres.
        if free not in self.weights:
            self.weights[free] = posture_weights(
                self.kin, self.settings, keep=free, w_keep=self.settings.w_free_posture
            )
        return self.weights[free]


@dataclass
class _Tracking:
    """The frames the per-frame IK tracked, with what every later stage needs of them."""

    times: np.ndarray
    Q: np.ndarray
    R: np.ndarray  # the COM reference per frame
    figures: list
    frames: _FrameContext
    touchdown: dict
    counts: dict
    tracked: _Tracked


def _tracked_times(request: MotionRequest, plan: _Plan, opts: _Settings) -> np.ndarray:
    """Times of the per-frame IK's frames: 1/ik_stride of the request's rate."""
    n_frames = max(2, int(math.ceil(request.rate * plan.duration / opts.ik_stride - ROUND_OFF)) + 1)
    return np.linspace(0.0, plan.duration, n_frames)


def _track(scene, ik: FrameIK, times, plan: _Plan, opts: _Settings, request: MotionRequest) -> _Tracking:
    """The per-frame IK along the plan at `times` (stopping at the first frame that fails
    the motion when the request says so)."""
    ch, kin = scene.character, ik.kin
    model, specs = ch.model, ch.effectors
    n_frames = len(times)
    starts = np.array([s.start for s in plan.stance])
    limbs = _Limbs(scene, kin, ik.settings, plan, opts)
    limb_columns = _limb_columns(ch)
    # effectors' soles against the mat plane, when the scene has a mat to stand on
    soles = _soles(scene) if np.any(scene.fixed_obstacles.support) else NO_SOLES
    floors = _Floors(soles)
    q = plan.q0
    kin.compute(q)
    last_query: QueryResult | None = None
    last_exempt: np.ndarray | None = None
    frames_q, refs, active_list = [], [], []
    figures, holds, exempts, frame_contacts = [], [], [], []
    touchdown: dict = {}
    relaxed = failed = 0
    stopped = None  # frame tracking stopped at, when it stopped early
    for k, t in enumerate(times):
        j = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(plan.stance) - 1))
        phase = plan.stance[j].phase
        contacts = [(specs[c.effector], c) for c in phase.contacts]
        in_contact = set(phase.effectors)
        targets, near_mat = limbs.targets(t, in_contact)
        exempt = scene.exempt_mask(sorted(in_contact | near_mat))
        swinging = {sp.name for sp, _ in targets}
        w_post = limbs.posture_weights(
            tuple(e for e in ch.effector_names if e not in in_contact and e not in swinging)
        )
        c_ref = plan.com_at(t)
        q_post = plan.posture_at(model, t)
        reuse = last_query if last_exempt is not None and np.array_equal(last_exempt, exempt) else None
        floor = floors.get(near_mat)
        res = ik.step(q, contacts, c_ref, targets, q_post, w_post, exempt, reuse, near_mat, floor)
        q = res.q
        relaxed += res.status == "relaxed"
        failed += res.status == "failed"
        # quality at the final configuration, from the IK's last query there, which also
        # gives the next frame its first collision constraints
        last_query, last_exempt = res.query, exempt
        fig = _figures(kin, res.query, contacts, soles)
        figures.append(fig)
        _record_touchdowns(kin, plan.swings, in_contact, t, touchdown)
        holds.append([_hold(sp, c, limb_columns) for sp, c in contacts])
        frame_contacts.append(contacts)
        exempts.append(exempt)
        frames_q.append(q.copy())
        refs.append(c_ref)
        active_list.append(tuple(sorted(in_contact)))
        if request.stop_early and (res.status == "failed" or _fails_now(fig, kin.com - c_ref)):
            stopped = k
            break
    planned_frames = n_frames
    if stopped is not None:
        times = times[: stopped + 1]
        n_frames = stopped + 1
    counts = {
        "relaxed_frames": int(relaxed),
        "failed_frames": int(failed),
        "frames": int(n_frames),
        "planned_frames": int(planned_frames),
        "stopped_early": stopped is not None,
        "newton_iterations": int(ik.iterations),
    }
    frames = _FrameContext(times, holds, frame_contacts, exempts, active_list, plan.swings, soles)
    return _Tracking(
        times,
        np.array(frames_q),
        np.array(refs),
        figures,
        frames,
        touchdown,
        counts,
        _Tracked(times, plan.duration, plan.swings, active_list, stopped),
    )


@dataclass(frozen=True)
class _Polished:
    """A motion's frames after a polishing stage, with their figures and verdict."""

    Q: np.ndarray
    R: np.ndarray
    figures: list
    frames: _FrameContext
    curve_times: np.ndarray  # per frame, the COM curve's time it was made for
    tracked: _Tracked
    quality: dict
    reason: str


def _reassessed(p: _Polished, Q, figures, touchdown, counts: dict) -> _Polished:
    quality, reason = _assess(p.tracked, figures, p.R, touchdown, counts)
    return dataclasses.replace(p, Q=Q, figures=figures, quality=quality, reason=reason)


def _filtered(scene, kin, settings, p: _Polished, opts: _Settings, counts: dict) -> _Polished:
    """The tracked frames smoothed over time, then their COM made to follow its curve
    (_smooth, _follow_com), each stage only on a motion that passed the last."""
    if not p.reason and opts.smoothing > 0.0 and len(p.Q) > 2:
        dt = float(p.frames.times[1] - p.frames.times[0])
        Q, figures, touchdown = _smooth(
            scene, kin, settings, p.Q, p.figures, p.frames, opts.smoothing / dt, opts.speed_cap
        )
        p = _reassessed(p, Q, figures, touchdown, counts)
    if not p.reason and opts.com_follow > 0.0 and len(p.Q) > 2:
        dt = float(p.frames.times[1] - p.frames.times[0])
        Q, figures, touchdown = _follow_com(
            scene, kin, settings, p.Q, p.figures, p.frames, p.R, opts.com_follow / dt, opts.speed_cap
        )
        p = _reassessed(p, Q, figures, touchdown, counts)
    return p


def _played(scene, kin, settings, p: _Polished, opts: _Settings, com_at, counts: dict) -> _Polished:
    """The frames at the playback rate: the tracked ones upsampled (when the IK ran at a
    fraction of it), rebalanced and retimed (_upsampled, _rebalance, _kept_retime), each
    stage only on a motion that passed the last."""
    if not p.reason and opts.ik_stride > 1:
        up = _upsampled(
            scene,
            kin,
            settings,
            p.Q,
            p.figures,
            p.frames,
            p.curve_times,
            com_at,
            opts.ik_stride,
            opts.speed_cap,
        )
        tracked = _Tracked(up.times, p.tracked.duration, p.tracked.swings, list(up.frames.active), None)
        counts.update(frames=len(up.times), planned_frames=len(up.times))
        p = dataclasses.replace(p, R=up.R, frames=up.frames, curve_times=up.curve_times, tracked=tracked)
        p = _reassessed(p, up.Q, up.figures, _touchdowns(kin, up.Q, up.frames), counts)
    if not p.reason and opts.rebalance and len(p.Q) > 4:
        Q, figures, touchdown = _rebalance(
            scene, kin, settings, p.Q, p.figures, p.frames, p.R, opts.speed_cap
        )
        p = _reassessed(p, Q, figures, touchdown, counts)
    if not p.reason and opts.joint_acceleration > 0.0 and len(p.Q) > 4:
        # twice: a frame the first pass pushed out of a collision or back into balance
        # may have a jolt of its own
        for _ in range(2):
            kept = _kept_retime(
                scene,
                kin,
                settings,
                p.Q,
                p.figures,
                p.frames,
                p.curve_times,
                com_at,
                p.tracked,
                counts,
                opts.joint_acceleration,
                opts.speed_cap,
            )
            if kept is None:
                break
            r, quality = kept
            tracked = _Tracked(
                r.times, r.clock(p.tracked.duration), r.frames.swings, list(r.frames.active), None
            )
            p = _Polished(r.Q, r.R, r.figures, r.frames, r.curve_times, tracked, quality, p.reason)
    return p


def _switches_of(swings) -> tuple:
    out = []
    for sw in swings:
        out.append(Switch(float(sw.lift_off), sw.effector, "lift"))
        if sw.target is not None:
            out.append(Switch(float(sw.touch_down), sw.effector, "touch"))
    out.sort(key=lambda s: (s.time, s.kind))
    return tuple(out)


def _generate(request: MotionRequest, scene: CollisionScene) -> Motion:
    t_start = time.perf_counter()
    ch = scene.character
    plan = _plan_of(request, ch)
    opts = _motion_settings(ch, request)
    times = _tracked_times(request, plan, opts)
    ik = FrameIK(scene, times[1] - times[0], IKSettings.for_character(ch), max_newton=request.max_newton)
    tr = _track(scene, ik, times, plan, opts, request)
    quality, reason = _assess(tr.tracked, tr.figures, tr.R, tr.touchdown, tr.counts)
    p = _Polished(
        tr.Q, tr.R, tr.figures, tr.frames, np.asarray(tr.frames.times, float), tr.tracked, quality, reason
    )
    # only a motion that passes is polished: one bound to be rejected keeps its frames
    p = _filtered(scene, ik.kin, ik.settings, p, opts, tr.counts)
    p = _played(scene, ik.kin, ik.settings, p, opts, plan.com_at, tr.counts)
    p = dataclasses.replace(p, quality={**p.quality, **_exact_clearances(scene, p.figures, p.frames.exempts)})
    C = np.array([f.com for f in p.figures])
    return Motion(
        character=ch.name,
        times=p.frames.times,
        curve_times=p.curve_times,
        q=p.Q,
        com=C,
        com_reference=p.R,
        contacts=tuple(p.frames.active),
        switches=_switches_of(p.frames.swings),
        quality=p.quality,
        status="ok" if not p.reason else "failed",
        reason=p.reason,
        seconds=time.perf_counter() - t_start,
    )


def peak_joint_acceleration(model, Q, times) -> float:
    """Largest joint acceleration of the frames Q at `times` (evenly spaced), rad/s^2, by
    finite differences of the actuated joints (as the bench's physics check measures it)."""
    if len(Q) <= 2:
        return 0.0
    return retiming.peak_acceleration(_joint_differences(model, Q), float(times[1] - times[0]))


def _fails_now(fig: _FrameFigures, gap: np.ndarray) -> bool:
    """A tracked frame that alone fails the motion by _judge's tolerances."""
    return (
        float(np.linalg.norm(gap[:2])) > COM_TOLERANCE
        or abs(float(gap[2])) > COM_HEIGHT_TOLERANCE
        or fig.drift > DRIFT_TOLERANCE
        or fig.min_distance < -PENETRATION_TOLERANCE
        or -min(fig.soles.values(), default=0.0) > FOOT_PENETRATION_TOLERANCE
        or fig.limit_margin < -JOINT_LIMIT_SLACK
    )


def _judge(quality, missing=()) -> str:
    if missing:
        return f"{', '.join(missing)} never landed"
    if quality["failed_frames"]:
        return f"the IK failed on {quality['failed_frames']} frames"
    if quality["any_collision"]:
        worst = min(
            ("itself", quality["min_distance_self"]),
            (quality.get("closest_obstacle") or "an obstacle", quality["min_distance_mat"]),
            ("the other character", quality["min_distance_other"]),
            key=lambda x: x[1],
        )
        return f"collision with {worst[0]} ({1000 * worst[1]:.1f} mm) on {quality['collisions']} frames"
    if quality.get("max_foot_penetration", 0.0) > FOOT_PENETRATION_TOLERANCE:
        return f"a foot or hand sinks {1000 * quality['max_foot_penetration']:.1f} mm into the mat"
    if quality["max_stance_drift"] > DRIFT_TOLERANCE:
        return f"stance contacts drift {1000 * quality['max_stance_drift']:.1f} mm"
    if quality["max_com_error"] > COM_TOLERANCE:
        return f"COM tracking error {100 * quality['max_com_error']:.1f} cm"
    if quality.get("max_com_height_error", 0.0) > COM_HEIGHT_TOLERANCE:
        return f"COM height tracking error {100 * quality['max_com_height_error']:.1f} cm"
    if quality["touchdown_error"] > TOUCHDOWN_TOLERANCE:
        return f"touch-down {1000 * quality['touchdown_error']:.1f} mm off target"
    if quality["joint_limit_margin"] < -JOINT_LIMIT_SLACK:
        return "joint limits exceeded"
    return ""


def _sole_figures(heights: list, active: list) -> tuple[float, float]:
    """(deepest sole below the mat on any frame, >= 0; lowest lifted sole on the frames
    strictly inside its flights, inf when none). The lift-off and touch-down frames are
    left out of the clearance: the sole leaves or meets the mat within them."""
    depth, clear = 0.0, math.inf
    for k, hs in enumerate(heights):
        for name, h in hs.items():
            depth = max(depth, -h)
            inside = all(name not in active[j] for j in (k - 1, k, k + 1) if 0 <= j < len(active))
            if inside and 0 < k < len(heights) - 1:
                clear = min(clear, h)
    return float(depth), float(clear)


def _make_swing(scene, kin, sw: Swing, opts: _Settings, goal_data, shapes) -> SwingCurve:
    ch = scene.character
    spec = ch.effector(sw.effector)
    if sw.start is None:
        M0 = pin.SE3(kin.data.oMf[spec.frame_id])
        n0 = None
    else:
        M0 = _se3_of(sw.start, spec)
        n0 = M0.rotation[:, 2].copy() if isinstance(sw.start, Contact) else None
    if sw.target is not None:
        M1 = _se3_of(sw.target, spec)
        n1 = M1.rotation[:, 2].copy()
        lands = True
    else:
        lands = False
        if goal_data is not None:
            M1 = pin.SE3(goal_data.oMf[spec.frame_id])
        else:
            lift = n0 if n0 is not None else np.array([0.0, 0.0, 1.0])
            M1 = pin.SE3(M0.rotation, M0.translation + opts.swing_height * lift)
        n1 = None
    height = opts.swing_height
    if sw.target is None:
        height = max(height, 0.0)
    curve = SwingCurve(sw.effector, sw.lift_off, sw.touch_down, M0, M1, n0, n1, height, lands)
    if sw.effector not in shapes:
        shapes[sw.effector] = _effector_shape(scene, spec)
    # raise the swing, a few centimetres at a time, until it clears the other player
    while curve.height < opts.max_height:
        if _is_clear(scene, shapes[sw.effector], curve, opts.clearance):
            break
        curve = SwingCurve(
            sw.effector,
            sw.lift_off,
            sw.touch_down,
            M0,
            M1,
            n0,
            n1,
            min(curve.height + RAISE_STEP, opts.max_height),
            lands,
        )
    return curve


# ---------------------------------------------------------------------------- root collisions


@dataclass(frozen=True)
class RootContact:
    """The first frame at which the root, placed where tracking the COM puts it, penetrates
    an obstacle or the other character deeper than the threshold."""

    frame: int
    time: float
    depth: float  # m, > 0
    normal: np.ndarray  # repulsion direction (from the obstacle toward the root)
    obstacle: str
    com_reference: np.ndarray


def root_penetration(motion: Motion, scene: CollisionScene, threshold: float = ROOT_THRESHOLD):
    """(RootContact or None, deepest penetration over the motion, m).

    The IK keeps the root out of obstacles by giving up COM tracking, so the actual frames
    hide the conflict; the root is tested where it would be if the COM were on its
    reference: shifted by the frame's tracking error.
    """
    ws = scene.workspace()
    first, deepest = None, 0.0
    kinds = (OBSTACLE, OTHER)
    if not scene.obstacles and scene.other_name is None:
        return None, 0.0
    for k, q in enumerate(motion.q):
        scene.update(ws, q)
        shift = motion.com_reference[k] - motion.com[k]
        r = scene.query(ws, 0.0, geoms=scene.root_geoms, kinds=kinds, minimum=True, shift=shift)
        for kind in kinds:
            d = r.minimum[kind]
            if d < -deepest:
                deepest = -d
            if first is None and d < -threshold:
                p = r.closest[kind]
                assert p is not None  # a kind with a finite minimum has its closest pair
                first = RootContact(
                    k,
                    float(motion.times[k]),
                    -float(d),
                    np.asarray(p.normal, float),
                    p.other_body,
                    np.asarray(motion.com_reference[k], float),
                )
    return first, float(deepest)


def _score(motion: Motion, root_depth: float, threshold: float):
    """Lower is better: clear root first, then a valid motion, then the smaller errors."""
    return (root_depth > threshold, not motion.ok, root_depth, motion.quality["max_com_error"])


def generate_with_root_adaptation(
    request: MotionRequest,
    transition_points,
    rebuild: Callable,
    *,
    threshold: float = ROOT_THRESHOLD,
    max_rounds: int = ROOT_ADAPTATION_ROUNDS,
    time_budget: float | None = ROOT_ADAPTATION_SECONDS,
) -> Motion:
    """Section 7.2's local adaptation of the COM curve to root collisions.

    `transition_points` (m, 3): the points the COM curve of `request` passes through;
    `rebuild(points) -> curve` returns the COM reference through moved points (a ComCurve,
    or for requests without one a callable / ComSamples), or None when a point leaves its
    phase constraints (see `two_pac_rebuilder`). When the root would penetrate deeper than
    `threshold`, the transition point nearest the COM at the first such frame moves along
    the obstacle's normal by the penetration depth plus twice the IK's safety distance
    (the paper moves it by the depth alone, which leaves the root pressed against the
    obstacle), the curve is rebuilt and animated
    again; this repeats until the root is clear, `rebuild` refuses, `max_rounds` is
    reached or `time_budget` (s, None for none) runs out. The best motion found is
    returned; `status` is "best_effort" when its root still collides (or it fails
    otherwise after adaptation), and `adaptation` records the rounds.
    """
    t0 = time.perf_counter()
    # the root test needs every frame of the curve, tracked or not
    request = _with(request, stop_early=False)
    points = np.array(transition_points, float).reshape(-1, 3)
    scene = CollisionScene(request.character, request.obstacles, request.other)
    settings = IKSettings.for_character(scene.character)
    clearance = 2.0 * max(settings.safety, settings.safety_other)

    def animate(req):
        m = generate_motion(req, scene)
        hit, depth = root_penetration(m, scene, threshold)
        # Below the threshold the paper lets the limbs resolve the collision. The root
        # cannot, and the IK then gives up COM tracking instead: while that fails the
        # motion, the shallower penetration is adapted as well.
        if hit is None and not m.ok and depth > COM_TOLERANCE:
            hit = root_penetration(m, scene, COM_TOLERANCE)[0]
        return m, hit, depth

    motion, hit, depth = animate(request)
    rounds = [_round(points, depth, motion)]
    best, best_score = motion, _score(motion, depth, threshold)
    current = request
    stop = "root clear"
    while hit is not None and len(points):
        if len(rounds) > max_rounds:
            stop = "max rounds"
            break
        if time_budget is not None and time.perf_counter() - t0 > time_budget:
            stop = "time budget"
            break
        i = int(np.argmin(np.linalg.norm(points - hit.com_reference, axis=1)))
        moved = points.copy()
        # by the penetration depth (the paper's alpha) plus the clearance the IK keeps from
        # obstacles, so that the root does not end the move pressed against it
        moved[i] = points[i] + (hit.depth + clearance) * hit.normal
        new_ref = rebuild(moved)
        if new_ref is None:
            stop = f"transition point {i} would leave its phase constraints"
            break
        points = moved
        if request.curve is not None or _is_curve(new_ref):
            current = _with(current, curve=new_ref, com=None)
        else:
            current = _with(current, com=new_ref, curve=None)
        motion, hit, depth = animate(current)
        rounds.append(_round(points, depth, motion, moved=i))
        score = _score(motion, depth, threshold)
        if score < best_score:
            best, best_score = motion, score
    return _adapted(best, best_score, rounds, stop, threshold, t0)


def _round(points, depth: float, motion: Motion, moved: int | None = None) -> dict:
    """One round of the root adaptation as its record keeps it."""
    out = {
        "points": points.tolist(),
        "root_penetration": depth,
        "status": motion.status,
        "reason": motion.reason,
    }
    if moved is not None:
        out["moved"] = moved
    return out


def _adapted(best: Motion, best_score, rounds: list, stop: str, threshold: float, t0: float) -> Motion:
    """The best motion of the adaptation, marked best_effort while its root collides."""
    root_clear = not best_score[0]
    status = best.status if root_clear else "best_effort"
    reason = best.reason
    if not root_clear:
        reason = f"the root still penetrates {1000 * best_score[2]:.0f} mm after adaptation ({stop})" + (
            f"; {best.reason}" if best.reason else ""
        )
    record = {
        "rounds": rounds,
        "stopped": stop,
        "seconds": time.perf_counter() - t0,
        "threshold": threshold,
        "root_clear": root_clear,
    }
    return dataclasses.replace(
        best,
        quality=dict(best.quality, max_root_penetration=best_score[2]),
        status=status,
        reason=reason,
        seconds=time.perf_counter() - t0,
        adaptation=record,
    )


def _is_curve(x) -> bool:
    return hasattr(x, "pieces") and hasattr(x, "phases")


def _with(request: MotionRequest, **changes) -> MotionRequest:
    return replace(request, **changes)


def two_pac_rebuilder(
    curve,
    c_start,
    kinematic,
    mass: float,
    goals=None,
    timing=None,
    dynamics: bool = True,
    tolerance: float = REBUILD_KIN_TOLERANCE,
) -> Callable:
    """`rebuild(points)` for a 2PAC ComCurve: the same phases, goals and timing through moved
    transition points, or None when a point leaves its phase constraints (outside the
    kinematic polytopes of the two phases it joins, or losing static equilibrium that it
    had)."""

    phases = list(curve.phases)
    K = [kinematic(p) for p in phases] if callable(kinematic) else list(kinematic)
    transitions = list(curve.transitions)
    timing = timing or trajectory.Timing()
    fewer = [
        phases[j] if len(phases[j]) <= len(phases[j + 1]) else phases[j + 1] for j in range(len(transitions))
    ]
    base_margin = [static_margin(fewer[j], t.point, mass) for j, t in enumerate(transitions)]
    margins = None
    if dynamics:

        def margins(phase, coms, accs):
            return dynamic_margins(phase, coms, accs, mass)

    def rebuild(points):
        points = np.asarray(points, float).reshape(-1, 3)
        new = []
        for j, (t, p) in enumerate(zip(transitions, points)):
            if not (trajectory.inside(K[j], p, tolerance) and trajectory.inside(K[j + 1], p, tolerance)):
                return None
            if static_margin(fewer[j], p, mass) < min(0.0, base_margin[j]) - ROUND_OFF:
                return None
            new.append(replace(t, point=p.copy()))
        try:
            return trajectory.two_pac(phases, c_start, K, new, goals, timing, margins)
        except (ValueError, trajectory.OutsidePolytope):
            return None

    return rebuild
