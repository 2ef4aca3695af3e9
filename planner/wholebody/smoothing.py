"""Temporal smoothing of a tracked motion, its stance contacts kept exact.

The per-frame IK meets its tasks one frame at a time. Where collision constraints between
flat hulls are active (a thigh against a thigh in a crossed stance), its active set changes
from one frame to the next and joints zigzag by a few hundredths of a radian at the frame
rate: accelerations of hundreds of rad/s^2, seen as a twitch, and the whole-body COM
jitters with them. A Gaussian filter over time, in the tangent space of the first frame,
removes that chatter. Each frame's stance contacts are then put back where they are held
by a few weighted Gauss-Newton steps that move the contact limbs' own joints first (the
base and every other joint weigh `other_weight` times more), so the COM the filter
smoothed stays where it is.

The first and last frames are not changed: a move starts from the previous posture and
ends on the one the contact planner validated. The filter's effect is blended in over
two standard deviations from either end.

`follow_com` moves one frame's whole-body COM to a target with its contacts held, for the
motion's COM polishing (planner.wholebody.motion._follow_com).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.wholebody.settings import (
    FOLLOW_REGULARISATION,
    HOLD_ITERATIONS,
    HOLD_REGULARISATION,
    HOLD_TOLERANCE,
    OTHER_WEIGHT,
    ROUND_OFF,
)


@dataclass(frozen=True)
class Hold:
    """A contact held in one frame: the frame `frame_id` at `placement` (6D for surface
    effectors, position only for point feet), put back by moving the velocity columns
    `columns` (the limb's own joints) first."""

    frame_id: int
    placement: pin.SE3
    full6: bool
    columns: tuple[int, ...]


def gaussian_weights(sigma_frames: float) -> np.ndarray:
    half = max(1, int(np.ceil(3.0 * sigma_frames)))
    k = np.arange(-half, half + 1, dtype=float)
    w = np.exp(-0.5 * (k / sigma_frames) ** 2)
    return w / w.sum()


def low_pass(X: np.ndarray, sigma_frames: float) -> np.ndarray:
    """X (frames, ...) Gaussian-filtered along the frames, ends padded with the end values
    (a move starts and ends at rest)."""
    n = X.shape[0]
    w = gaussian_weights(sigma_frames)
    half = (w.size - 1) // 2
    padded = np.concatenate([np.repeat(X[:1], half, axis=0), X, np.repeat(X[-1:], half, axis=0)])
    Y = np.zeros_like(X, dtype=float)
    for i, wi in enumerate(w):
        Y += wi * padded[i : i + n]
    return Y


def filter_tangent(X: np.ndarray, sigma_frames: float, share=None) -> np.ndarray:
    """X (frames, nv) low-passed along the frames, blended back to X near both ends and
    where `share` (per frame, 0 to 1) is below 1."""
    n = X.shape[0]
    ramp = np.minimum(np.arange(n), np.arange(n)[::-1]) / max(2.0 * sigma_frames, ROUND_OFF)
    blend = np.clip(ramp, 0.0, 1.0)
    if share is not None:
        blend = blend * np.asarray(share, float)
    return X + blend[:, None] * (low_pass(X, sigma_frames) - X)


def eased_off(frames: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Per-frame share of the filter: 0 on the marked frames and for two standard
    deviations around them, back to 1 gradually (the share itself low-passed)."""
    reach = max(1, int(np.ceil(2.0 * sigma_frames)))
    near = np.convolve(np.asarray(frames, float), np.ones(2 * reach + 1), mode="same") > 0
    share = 1.0 - low_pass(near.astype(float), sigma_frames)
    share[near] = 0.0
    return share


def _hold_error(data, hold: Hold) -> np.ndarray:
    M = data.oMf[hold.frame_id]
    if hold.full6:
        return pin.log6(M.inverse() * hold.placement).vector
    return hold.placement.translation - M.translation


def _hold_jacobian(model, data, hold: Hold) -> np.ndarray:
    J = pin.getFrameJacobian(model, data, hold.frame_id, pin.LOCAL)
    return J if hold.full6 else data.oMf[hold.frame_id].rotation @ J[:3]


def project_holds(
    model,
    data,
    q: np.ndarray,
    holds,
    other_weight: float = OTHER_WEIGHT,
    iterations: int = HOLD_ITERATIONS,
    tolerance: float = HOLD_TOLERANCE,
) -> np.ndarray:
    """q moved to meet `holds` (weighted minimum-norm Gauss-Newton steps), its joints kept
    within their limits: a joint a step takes past one stops there and the next steps move
    the others (clipping afterwards would undo the hold: measured on upsampled frames with
    a HyQ knee at its stop, 1.0-1.3 mm of stance drift)."""
    if not holds:
        return q
    w = np.full(model.nv, other_weight)
    for h in holds:
        w[list(h.columns)] = 1.0
    mobility = 1.0 / w
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        e = np.concatenate([_hold_error(data, h) for h in holds])
        if np.max(np.abs(e)) < tolerance:
            break  # most frames already hold their contacts: no Jacobians for them
        J = np.vstack([_hold_jacobian(model, data, h) for h in holds])
        Jw = J * mobility
        dq = Jw.T @ np.linalg.solve(Jw @ J.T + HOLD_REGULARISATION * np.eye(e.size), e)
        q = _stopped_at_limits(model, pin.integrate(model, q, dq), mobility)
    return q


# _limited per model, keyed by identity: each entry holds its model, so that the id stays
# its own (the models are the characters' loaded ones, cached for the process anyway)
_LIMITED: dict = {}


def _limited(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(configuration indices, velocity indices, lower, upper limits) of the one-dof joints
    past the root: read once per model, not on every Gauss-Newton step."""
    key = id(model)
    if key not in _LIMITED:
        qi, vi = [], []
        for j in range(2 if model.joints[1].nq > 1 else 1, model.njoints):
            jm = model.joints[j]
            if jm.nq == 1 and jm.nv == 1:
                qi.append(jm.idx_q)
                vi.append(jm.idx_v)
        q_idx = np.array(qi, int)
        lo, hi = model.lowerPositionLimit[q_idx], model.upperPositionLimit[q_idx]
        _LIMITED[key] = (model, (q_idx, np.array(vi, int), lo, hi))
    return _LIMITED[key][1]


def _stopped_at_limits(model, q: np.ndarray, mobility: np.ndarray) -> np.ndarray:
    """q with its one-dof joints clipped to their limits, and those it clipped made
    immobile (`mobility` zeroed there, in place) for the steps that follow."""
    qi, vi, lo, hi = _limited(model)
    x = q[qi]
    over = (x < lo) | (x > hi)
    if not over.any():
        return q
    q = q.copy()
    q[qi] = np.clip(x, lo, hi)
    mobility[vi[over]] = 0.0
    return q


def clip_joints(model, q: np.ndarray) -> np.ndarray:
    """q with its joints within the model's limits (the root's own coordinates carry no
    limits worth the name: a free flyer's are +-1)."""
    j0 = model.joints[1].idx_q + model.joints[1].nq
    q = q.copy()
    q[j0:] = np.clip(q[j0:], model.lowerPositionLimit[j0:], model.upperPositionLimit[j0:])
    return q


def smooth_frames(
    model, Q: np.ndarray, holds, sigma_frames: float, other_weight: float = OTHER_WEIGHT, share=None
) -> np.ndarray:
    """Frames Q (n, nq) smoothed over time (by `share` of the filter per frame, default
    all), frame k's `holds[k]` met again, joints within the model's limits."""
    if sigma_frames <= 0.0 or len(Q) < 3:
        return Q
    q0 = Q[0]
    X = np.array([pin.difference(model, q0, q) for q in Q])
    Xs = filter_tangent(X, sigma_frames, share)
    data = model.createData()
    out = np.empty_like(Q)
    out[0], out[-1] = Q[0], Q[-1]
    for k in range(1, len(Q) - 1):
        q = project_holds(model, data, pin.integrate(model, q0, Xs[k]), holds[k], other_weight)
        out[k] = clip_joints(model, q)
    return out


def spread_corrections(D: np.ndarray, corrected: np.ndarray, reach: int) -> np.ndarray:
    """Corrections D (frames, nv), made on the `corrected` frames only, carried over to
    the `reach` frames on either side with a linearly decreasing share (the largest
    carried correction wins where two meet), so that a frame pushed out of a collision
    does not jump away from its neighbours. Corrected frames keep their own."""
    n = D.shape[0]
    out = np.zeros_like(D)
    best = np.zeros(n)
    norms = np.linalg.norm(D, axis=1)
    for j in np.flatnonzero(corrected):
        # reach is an int; numpy's max/min stubs lose it
        for k in range(max(0, j - reach), min(n, j + reach + 1)):  # type: ignore[call-overload]
            w = 1.0 - abs(k - j) / (reach + 1.0)
            if corrected[k] or w * norms[j] <= best[k]:
                continue
            best[k] = w * norms[j]
            out[k] = w * D[j]
    out[corrected] = D[corrected]
    return out


def movable_columns(model, frame_ids) -> np.ndarray:
    """Velocity columns of the joints between the root and the given frames (the root's
    own included): the body's structure, without the grippers or the head, which would
    move the COM by a hair at the price of a finger in the mat."""
    mask = np.zeros(model.nv, bool)
    for fid in frame_ids:
        j = model.frames[fid].parentJoint
        while j > 0:
            jm = model.joints[j]
            mask[jm.idx_v : jm.idx_v + jm.nv] = True
            j = model.parents[j]
    return mask


def follow_com(
    model,
    data,
    q: np.ndarray,
    com_target: np.ndarray,
    holds,
    keep,
    mobility: np.ndarray,
    iterations: int = HOLD_ITERATIONS,
) -> np.ndarray:
    """q moved so that its whole-body COM is at `com_target`, its `holds` met and the
    positions of the frames `keep` (limbs in flight) kept where they are:
    weighted minimum-norm Gauss-Newton steps, joint j moved in proportion to
    `mobility[j]` (0: not at all), its joints kept within their limits (as project_holds)."""
    pin.framesForwardKinematics(model, data, q)
    kept = [Hold(fid, data.oMf[fid].copy(), False, ()) for fid in keep]
    rows_of = list(holds) + kept
    free = np.array(mobility, float)  # a copy: joints stopped at a limit are zeroed in it
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        c = pin.centerOfMass(model, data, q)
        e = np.concatenate([_hold_error(data, h) for h in rows_of] + [np.asarray(com_target, float) - c])
        if np.max(np.abs(e)) < HOLD_TOLERANCE:
            break
        Jc = pin.jacobianCenterOfMass(model, data, q)
        J = np.vstack([_hold_jacobian(model, data, h) for h in rows_of] + [Jc])
        Jw = J * free
        dq = Jw.T @ np.linalg.solve(Jw @ J.T + FOLLOW_REGULARISATION * np.eye(e.size), e)
        q = _stopped_at_limits(model, pin.integrate(model, q, dq), free)
    return q
