"""Tuning values of the whole-body stage, each with its unit and why it is what it is.

One home per stage: `planner.centroidal.settings` holds the centroidal plan's,
`planner.game.settings` the game's; values a character may override live in its TOML
(`[ik]`, `[motion]`, `[collision]`) with the defaults here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# ------------------------------------------------------------------ acceptance of a motion
# One set of tolerances, checked on every move's frames by the motion (motion._judge) and by
# the turn (turn._balance_fault, the posture's clearance from the other player).
# How far the whole-body COM may stray from its 2PAC curve. Balance is not what these keep:
# eq (1) is checked on the frames' own COM (validation.validate_motion, turn._balance_fault).
# They keep the motion the plan's: horizontally within the transition points' depth in their
# static regions ([transition] com_margin, 2 cm), so that near a switch the body is where
# the plan found margin. Measured on 265 draws of the bench's Talos-HyQ games (seeds 0-3,
# each replayed on its own state) against 1 cm and 3 cm: 96 -> 105 draws answered (9 of the
# 61 that stopped on tracking; 3 cm / 6 cm: 13), none lost, every new move's frames valid by
# the bench's independent check (planner.bench.physics).
COM_TOLERANCE = 0.02  # m, horizontal
# m, vertical: the height is the posture's to adjust (a lifted leg raises the COM)
COM_HEIGHT_TOLERANCE = 0.05
# m: how far a held contact may slip over the motion: a sliding foot is what a viewer
# would see; a millimetre is not, and the IK holds contacts to 1e-4 m (contact_tolerance)
DRIFT_TOLERANCE = 1e-3
# m: how far a landing limb may end from its target on the dot (the per-frame IK's effector
# tolerance is 1 mm; 5 mm is still well inside a dot)
TOUCHDOWN_TOLERANCE = 5e-3
PENETRATION_TOLERANCE = 1e-4  # m: touching within round-off is not a collision
# Feet and hands may rest on the mat, so the collision checks exempt them near contacts; their
# depth below the mat plane is measured on its own and limited to this (m).
FOOT_PENETRATION_TOLERANCE = 2e-3

# Acceptance of the whole-body motion's physics (eq (1) on its own frames): no frame whose
# COM is outside the static region of its contacts (beyond round-off and the IK's COM
# tracking), and no frame whose acceleration breaks eq (1). The motion's last polishing
# pass (planner.wholebody.motion._rebalance) repairs the frames it can; a move keeping one it could
# not is not played. Measured on the bench's Talos-HyQ games (seeds 0-5 x 30 turns) against
# allowing a tenth of the frames: moves with every frame valid 99.4 -> 100 %, peak COM
# acceleration 23.7 -> 4.7 m/s^2 (a touch-down that snapped), spins 41.4 -> 40.9 %.
MAX_OUTSIDE = 1e-3  # m

# ------------------------------------------------------------------ numerical round-off
# Not tolerances anyone tunes: what separates "equal" from "different" for float results.
ROUND_OFF = 1e-9  # times (s), speed ratios, positions (m) compared after arithmetic
TINY = 1e-12  # a norm or a time (s) below this is zero: no direction, no interval
JOINT_LIMIT_SLACK = 1e-6  # rad: a joint this far past its limit is at it (QP round-off)
SAME_PLACE = 1e-6  # m: an effector moved less than this between phases stayed put

# ------------------------------------------------------------------ collision scenes
# (planner.wholebody.collision)
# m: every capsule fitted to a body's vertices is grown by this, so that the vertices that
# define its radius are inside it despite the round-off of the fit
CAPSULE_PADDING = 1e-9
# the other player's placed bodies are cached per (character, q): the player who is not
# moving keeps one configuration for a whole turn, so entries are reused across its draws;
# the size only bounds memory (an entry is one character's bodies, a few kB)
OTHER_BODIES_CACHE = 64
# m: a minimum-distance query (the figures of a frame, not the IK's rows) also evaluates the
# pairs whose cheap lower bound is within this of the margin, so that the minimum it reports
# is the exact one rather than a bound
MINIMUM_SLACK = 0.05
# pairs in doubt above which the bounding spheres are tested before the capsules: a first
# query (no previous distances) has hundreds of pairs in doubt and the spheres drop most;
# later queries have a few dozen, where the extra pass costs more than it saves
SPHERE_PASS = 128

# ------------------------------------------------------------------ per-frame IK and its rows
# (planner.wholebody.ik: collision_rows, solve_step; IKSettings below are the weights)
MAX_PUSH = 0.01  # m: how far one iteration is asked to push bodies apart
MAX_SLACKS = 40  # relaxed QPs: one slack per inequality up to this many rows
PATCH_DISTANCE = 0.015  # m: pairs closer than this get their contact patch linearised
MAX_PATCHES = 8  # pairs whose contact patch gets extra rows (see collision_rows)
# m: pairs deeper than this get no patch rows: deep inside each other the witness points
# are no surface to linearise
PATCH_DEPTH = 0.01
# m: a patch is the body's vertices within this band of the witness point along the normal
# (a sole's face, a hand's palm), and only those farther than 1 cm from it add rows (the
# witness point has its own row): PATCH_SPREAD_SQUARED is that distance squared, m^2
PATCH_BAND = 0.01
PATCH_SPREAD_SQUARED = 1e-4
# |n_x| below which a patch's first tangent is built from e_x (else from e_y): any value
# away from 1 avoids the degenerate cross product
TANGENT_SWITCH = 0.9
# Hessian regularisation of every IK step: keeps the QP strictly convex when a task's
# Jacobian has a null space the damping does not fill (its bias is below the QP tolerance)
STEP_REGULARISATION = 1e-9
# m: the per-frame Newton iterations go on while the COM is this far out of its
# linearised box (the box is met exactly at the linearisation point only)
COM_BOX_TOLERANCE = 1e-5


@dataclass(frozen=True)
class IKSettings:
    """Weights and tolerances; a character's TOML may override any of them in `[ik]`."""

    w_com: float = 100.0
    w_effector: float = 100.0  # swing position (rotation: w_effector * w_rotation)
    # a swinging effector within the touch zone of the mat (lift-off, touch-down), where
    # the mat's collision rows exempt it and only this task keeps it out; None: w_effector
    w_effector_touch: float | None = None
    # m: longest position error of that task per iteration (ik.solve_step): a hand whose
    # path enters the touch zone centimetres away from it is brought in over frames, not
    # yanked in one (which throws the COM off its curve)
    touch_step: float = math.inf
    w_rotation: float = 0.3
    w_posture: float = 1e-3  # toward the posture reference, per joint
    w_base_rotation: float = 1e-3  # toward an upright base
    w_damping: float = 1e-2  # on the displacement of one frame / one iteration
    w_soft_contact: float = 1e5  # contacts when the hard problem is infeasible
    w_slack: float = 1e6  # slack of relaxed inequalities
    influence: float = 0.03  # m: pairs closer than this get a constraint
    safety: float = 0.005  # m: distance the damper keeps (self, mat)
    safety_other: float = 0.01  # m: distance kept from the other character
    damper: float = 0.5  # xi: share of the gap to d_s closable per iteration
    limit_margin: float = 1e-4  # rad: stay this far inside joint limits
    contact_tolerance: float = 1e-4  # m (and rad / m for rotation) for Newton convergence
    correction_step: float = 0.03  # rad (m for the base): bound of the Newton corrections
    base_rotation_step: float = 0.03  # rad: bound of the base rotation per iteration
    com_tolerance: float = 2e-3  # m (the motion's acceptance: COM_TOLERANCE)
    com_vertical_share: float = 1.0  # weight of the COM task's vertical row, share of w_com
    effector_tolerance: float = 1e-3  # m (touch-down acceptance: TOUCHDOWN_TOLERANCE)
    # Smoothness of the per-frame IK (FrameIK). Off by default (the values below reproduce
    # the unbounded IK) until the plans are trackable with them: with joint accelerations
    # bounded at 38 rad/s^2, swings of 0.13 s (tests/test_motion step_move, default Timing)
    # cannot follow their curve, and holding free arms (w_free_posture 1) loses COM tracking
    # where the 2PAC curve is reachable only by moving them. Measured settings that meet
    # the smoothness targets: frame_com_tolerance 1e-3, velocity_share 0.88,
    # max_joint_acceleration 38, max_com_acceleration 4.5, w_free_posture 0.03.
    # Frames whose Newton iterations stop anywhere within a 2 mm COM tolerance make the
    # COM jitter by millimetres from frame to frame, i.e. finite-difference accelerations
    # of several m/s^2 at 50 Hz; the COM box bounds them outright.
    frame_com_tolerance: float = 2e-3  # m: COM tolerance of the per-frame Newton iterations
    velocity_share: float = 1.0  # joint speeds at most this share of the URDF limits
    max_joint_acceleration: float = math.inf  # rad/s^2: bound on a frame's change of joint speed
    max_com_acceleration: float = math.inf  # m/s^2: bound on the COM's (inequality, may give way)
    w_free_posture: float = 1e-3  # limbs neither in contact nor swinging: posture weight

    @classmethod
    def for_character(cls, character) -> IKSettings:
        cfg = character.config.get("ik", {}) if hasattr(character, "config") else {}
        known = {k: float(v) for k, v in cfg.items() if k in cls.__dataclass_fields__}
        return cls(**known)


# ------------------------------------------------------------------ posture search
# (planner.wholebody.ik.solve_posture: a static, collision-free target posture)
STALL = 8  # solve_posture gives up after this many iterations without progress
# A pass that stays far from its contacts and barely closes on them stops: after
# SLOW_PASS_START iterations, a contact error above SLOW_PASS_ERROR (m) that fell by less than
# SLOW_PASS_SHARE of itself over the last SLOW_PASS_LAG iterations. Measured on the 557 Talos
# posture searches of the bench's 414 first-pass draws (seeds 0-5): the 386 that failed ran
# 14571 iterations against 2993 for the 171 that succeeded; this rule cuts 2227 failed ones
# and no successful search (the least strict of the rules that cut none, scanned over 4
# thresholds, shares, lags and starts).
SLOW_PASS_START = 8
SLOW_PASS_ERROR = 0.08
SLOW_PASS_SHARE = 0.2
SLOW_PASS_LAG = 3
# m: a failed first pass that never met the other character is searched on from where it
# ended (ik.solve_posture) only when it came this near its contacts: of the same 557
# searches, those a second pass saved had come within 18 mm, and a pass that ended farther
# off and never met the other character only repeats its stall. (One that met it is searched
# again without it whatever its distance: the other character may hold a limb back by more.)
RETRY_REACH = 0.05
FAR_CONTACT = 0.02  # m: contacts farther than this are tasks, not equalities
POSTURE_DAMPER = 0.8  # collision damper (IKSettings.damper is the per-frame IK's)
TRUST_RADIUS = 0.25  # rad (or m) per iteration: the trust region's largest size
TRUST_MIN = 0.02  # its smallest
BASE_TRUST_SHARE = 0.4  # the base turns the whole body: this share of the region
# the trust region halves after an iteration that more than doubled the contact error (and
# the error is above POSTURE_PROGRESS_FLOOR, m, below which doubling is noise), and grows by
# TRUST_GROWTH after one that did not
POSTURE_PROGRESS_FLOOR = 1e-4
TRUST_GROWTH = 1.5
# damping of the posture search's steps: far lighter than the per-frame IK's (w_damping
# 1e-2), so that postures converge in a few steps, yet nonzero near singular limbs
POSTURE_DAMPING = 1e-3
# converged: contact and COM errors below this share of their tolerances, no joint moving
# more than POSTURE_STILL (rad) and every collision row met within ROW_TOLERANCE (m)
POSTURE_CONVERGED_SHARE = 0.1
POSTURE_STILL = 0.02
ROW_TOLERANCE = 1e-4
# m: a posture's COM this far outside its region's rows is outside it (the QP's round-off)
REGION_TOLERANCE = 1e-4
# an iteration is progress when it lowers the best error to this share of it
POSTURE_PROGRESS = 0.9
# defaults of solve_posture's keyword arguments (the turn passes its own)
POSTURE_MAX_ITER = 60  # Gauss-Newton iterations
POSTURE_COM_TOLERANCE = 2e-3  # m
POSTURE_CONTACT_TOLERANCE = 1e-3  # m
LIFT_CLEARANCE = 0.05  # m: a lifted effector's height above the mat
# the rejection message blames a body kept clear when a body is within TIGHT_CLEARANCE (m)
# of another and the contact is missed by less than NEAR_MISS (m)
TIGHT_CLEARANCE = 0.01
NEAR_MISS = 0.02
# m: a lifted effector lower than its required clearance by more than this is rejected
LIFT_SHORTFALL = 1e-3
# repair_collisions' defaults: the gap it opens between pairs (m), a millimetre beyond
# PENETRATION_TOLERANCE, and the cap on its Gauss-Newton iterations
REPAIR_GAP = 1e-3
REPAIR_ITERATIONS = 5

# ------------------------------------------------------------------ retiming
# (planner.wholebody.retiming: the time law that bounds joint accelerations)
RETIME_REACH = 50  # segments retimed on either side of a frame accelerating too fast
RETIME_MIN_RATE = 0.02  # y >= this: a segment lasts at most ~7 frames' time
# largest change of y from a segment to the next: the retiming's linearisation holds to
# second order in it, and a gentle time law keeps resampled frames close to it
RETIME_MAX_RATE_STEP = 0.1
RETIME_SLACK_COST = 1e4  # per unit of excess acceleration (rad/s^2 * dt^2): last resort
# a joint's acceleration row is kept when it could exceed the bound anywhere in the box
# y <= 1; this share (just under 1) also keeps the rows that reach it only within round-off
RETIME_KEEP_SHARE = 0.999
# iteration cap of the retiming LP (one window: about 2 x RETIME_REACH rates): it bounds
# the cost of a degenerate LP; one that stops at it counts as failed (no retiming there)
RETIME_LP_ITERATIONS = 20000

# ------------------------------------------------------------------ smoothing
# (planner.wholebody.smoothing: the temporal filter and the projections that follow it)
OTHER_WEIGHT = 100.0  # weight of the base and the other limbs' joints in project_holds
# Gauss-Newton iterations and residual (m, rad) of the projections of a smoothed frame back
# onto its contacts (project_holds) and its COM (follow_com): the filter moves a frame by
# millimetres; the loops stop once the residual is below HOLD_TOLERANCE, and the cap
# bounds their cost per frame
HOLD_ITERATIONS = 3
HOLD_TOLERANCE = 1e-7
# Tikhonov terms of those minimum-norm steps: keep J J^T invertible when holds coincide
# (a sole's rows), at a bias far below HOLD_TOLERANCE
HOLD_REGULARISATION = 1e-10
FOLLOW_REGULARISATION = 1e-9

# ------------------------------------------------------------------ motion: polishing
# (planner.wholebody.motion: the passes after the per-frame IK)
# m: a frame whose bodies all moved less than this since a frame with known distances reuses
# them (lowered by the displacement: distance is 1-Lipschitz in it) instead of a new query;
# half a millimetre keeps the reused minimum within 1 mm (both bodies of a pair moved) of
# the true one, and only ever below it (motion._frame_figures). Further away, a frame reuses
# them only while, so lowered, they all stay above FIGURE_MARGIN (no pair can be within it);
# the record's least distances are made exact at the end either way
REUSE_DISTANCE = 5e-4
# m: the margin of the frames' own collision queries, which want minima, not constraint rows.
# Distances to the mat and the other character above it are only bounded (at least this,
# motion._exact_clearances makes the record's exact): a frame reusing such a bound, lowered
# by twice REUSE_DISTANCE, must still be above PENETRATION_TOLERANCE's collision
FIGURE_MARGIN = 2e-3
# m, per axis: how far from its curve planner.centroidal.balance may move a frame's COM (within
# COM_TOLERANCE in norm, so that a rebalanced motion still tracks its curve)
BALANCE_TOLERANCE = 0.007
BALANCE_HEIGHT_TOLERANCE = 0.02  # m: the same for its height (within COM_HEIGHT_TOLERANCE)
MAX_REPAIR = 0.01  # rad: largest correction _repaired applies to a smoothed frame
# Share of the URDF joint speed limits that smoothing may reach (issue 9: at most 90 %);
# the per-frame IK keeps to its own, lower velocity_share, and the filter's ramps where it
# is eased off add a little speed of their own.
SPEED_CAP = 0.9
# rad/s^2: issue 9's bound on joint accelerations (0.8 rad/s per frame at 50 Hz), and the
# share of it the retiming LP aims at (its linearisation and the resampling cost a few %)
JOINT_ACCELERATION = 40.0
RETIME_SHARE = 0.9
# retimings tried, each aiming lower by the share of the peak it missed by
RETIME_ATTEMPTS = 3
# frames on either side of a resampled frame pushed out of a collision that take a share of
# its correction (as _repaired's at the default smoothing): a 2 mm COM shift spread so is
# 2 m/s^2 at most, alone 10 (see _spread_repairs)
RETIME_REPAIR_REACH = 4

# ------------------------------------------------------------------ motion: swings and root adaptation
ROOT_THRESHOLD = 0.05  # m: deeper root penetrations move a transition point
LIFT_TIME = 0.5  # s: a lift released at the end of its curve is animated after it
MIN_FLIGHT = 0.1  # s: an effector needs at least this long to fly to a contact
RAISE_STEP = 0.03  # m: how much a swing is raised at a time to clear the other player
# Defaults of a character's [motion] table (characters/*.toml set their own, with the
# measurements behind them); used by a character whose table leaves a key out.
SWING_HEIGHT = 0.08  # m: apex of a swing's lift above its contact
# m: a swing is raised until its limb keeps this from the other player and from obstacles that are
# not supports
SWING_CLEARANCE = 0.04
# m: a swinging limb lower than this is near the mat: exempt from the mat's collision rows, as a
# contact is (lift-off, touch-down)
TOUCH_ZONE = 0.03
# The soles of limbs in that zone keep above the mat plane by hard rows instead (ik.Floor): a
# body at most FLOOR_REACH (m) above it gets rows, for its lowest vertex and the extremes along x
# and y of those within FLOOR_BAND (m) of it (a tilted sole's low corners; a flat sole's four).
# Without them a foot that could not keep up with its swing near touch-down was pressed 2-7 mm into
# the mat to make up the distance, and the move was rejected (7 draws of seeds 0-3).
FLOOR_REACH = 0.02
FLOOR_BAND = 0.003
MAX_SWING_HEIGHT = 0.6  # m: swings are raised by RAISE_STEP up to this, then given up on
# the sweep check of a swing (motion._is_clear): SWEEP_SAMPLES placements along the middle of
# the path (SWEEP_END_SHARE of it left out at either end, where the contact's own clearance
# rules), bodies farther than SWEEP_HORIZON (m) not measured, and near an end the need
# capped at that end's clearance less SWEEP_END_MARGIN (m)
SWEEP_SAMPLES = 15
SWEEP_END_SHARE = 0.05
SWEEP_HORIZON = 0.3
SWEEP_END_MARGIN = 0.002
# share of a swing's path at either end where its orientation stays that of the contact
# (a sole leaves and lands flat; it turns in the middle half)
TURN_START = 0.25
# bisection steps inverting the minimum-jerk law: 2^-30 of the path is below round-off
BISECTIONS = 30
# m: polytope membership tolerance of the root adaptation's moved transition points (looser
# than the plan's: they are moved along a normal by a computed depth)
REBUILD_KIN_TOLERANCE = 1e-6
# defaults of generate_with_root_adaptation (section 7.2): rounds of moving a transition
# point, and a clock budget (the game does not call it: its turn remedies tracking
# failures by section 8.2's counted rounds, planner.game.turn._retried)
ROOT_ADAPTATION_ROUNDS = 6
ROOT_ADAPTATION_SECONDS = 2.0
