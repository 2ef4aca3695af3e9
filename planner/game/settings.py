"""Tuning values of the game stage (mat, contact planner, one turn, engine and its game options,
scripted games, exhaustive planner), each with its unit and why it is what it is.

One home per stage: `planner.wholebody.settings` holds the whole-body stage's (the acceptance
tolerances the turn applies too); values a character may override live in its TOML (e.g.
`[transition] com_margin`) with the defaults here; a game's options (engine.default_options)
take their defaults from the "game options" section, and a game may set its own.
Where no reason is recorded, the comment says what the value trades off: those are not
measured.
"""

from __future__ import annotations

# ---- the mat (planner.game.mat)
# Rows of dots along the mat's long axis: the board game's mat, six rows of the four colours.
ROWS = 6
# m: the collision box's depth below its top face. No reason is recorded; the game plays on
# the top face (z = 0), so the thickness matters only to what lies below it.
THICKNESS = 0.02
# Decimals to which a start stance's figures (squared displacement in pitches^2, translation
# in m) are rounded before they are compared, so that round-off cannot break a tie that the
# rule breaks (nearest its end, then the long axis, then +y). Not measured: finer than any
# real difference between two lattice placements, coarser than round-off.
STANCE_TIE_DIGITS = 6

# ---- contact planner (planner.game.contact_planner)
# m: depth below which an intersection counts as empty: solver round-off only.
DEPTH_TOL = -1e-6
# m: static margin of the target COM, tried in this order: the COM is kept this far inside
# the support region and the kinematic polytope (shrunk by the same amount) when they allow
# it. No reason is recorded for the values; a deeper target keeps the posture balanced
# against the whole-body COM's error, a shallower one lets a narrow stance have a target at
# all, and 0 is the last resort. The first is com_region's default margin.
TARGET_COM_MARGINS = (0.04, 0.02, 0.0)
# m: a contact is on a dot when all its contact points lie in the disc; point feet have a
# rounded sole of a couple of centimetres, kept inside as well.
POINT_FOOT_RADIUS = 0.02
# m kept between the contact and the dot's rim. No reason is recorded; it trades the play
# the dot leaves a placement (nearer the limb's home) for room to land off the placement and
# still be on the dot.
DOT_MARGIN = 0.005
# m (in the plane): a dot this near the base gives a hand no direction to face: it keeps the
# heading. Round-off only.
FACING_MIN_DISTANCE = 1e-6
# Norm below which a row of an H-representation is a zero row (the constraint 0 <= b): it is
# divided by 1, not by its norm. Round-off only.
ZERO_ROW_NORM = 1e-12
# m: depth of static region (support region alone) that a dot the kinematic polytopes reject
# needs, with and without the moving effector, to be tried on a character whose TOML says
# [planning] beyond_polytopes: a region of zero width (two point feet, a segment) holds a COM
# only exactly on it, which no whole-body posture reaches. Not measured: a centimetre, half
# the second of TARGET_COM_MARGINS.
BEYOND_MIN_DEPTH = 0.01
# m: bound on the depth the intersection LP looks for (an unbounded intersection has no
# deepest point; a negative depth is then minus the missing overlap, up to it). Far beyond
# the depths the game asks of a region (centimetres: TARGET_COM_MARGINS, lift_margin); not
# measured.
DEPTH_CAP = 0.5
# Share of its depth that a COM region shallower than the margin asked keeps inside: half
# leaves a ball of half the depth around its deepest point for the IK to choose in, where the
# whole depth would leave that point alone. Not measured.
SHALLOW_MARGIN_SHARE = 0.5
# Decimals to which a candidate's travel (m) is rounded before ranking, so that round-off
# cannot reorder candidates that are as near (the deeper one first, then by dot id).
RANK_DIGITS = 9

# ---- one turn (planner.game.turn)
# Gauss-Newton iterations of a target posture: accepted postures converge in < 20 here; the
# cap bounds what an unreachable candidate costs (an iteration count, not a clock, so games
# replay identically).
POSTURE_ITERATIONS = 25
# m of COM a transition point keeps inside the static region of the phase with fewer
# contacts, unless a character's [transition] table sets its own com_margin (each shipped
# character does, with its reason: Talos 2 cm, measured; HyQ and ANYmal 3 cm, the room a
# three-foot support triangle has). This default, for a character without one, is not
# measured.
COM_MARGIN = 0.03
# Shares of the way from each transition point to the centre of its feasible set, one
# round each, tried when the motion cannot track its COM curve (turn._retried): half the
# way first keeps the curve nearer the 2PAC one, the whole way last; two rounds bound what
# a failing move costs. The shares are not measured against others.
FALSE_POSITIVE_SHARES = (0.5, 1.0)
# m: how far a kinematic polytope is grown beyond the COM it must hold (turn._containing):
# round-off only, so that the COM the body stands at is inside, not on a face.
CONTAINING_SLACK = 1e-6
# m: half-side of the box around a lift-off posture's COM that holds the swing phase's COM
# curve (turn._through_lift_off): both transition points and the curve between them stay
# within this of a COM the whole body reached with every old contact held, its region deep
# in the swing stance's support (TARGET_COM_MARGINS), so the box keeps inside it. Measured
# against 2 cm on the first passes of seeds 0-5 replayed (the 216 draws refused without the
# posture): 18 against 17 answered.
KEY_BOX = 0.01
# Share of its curve's duration that the COM has covered when a free effector (a hand in
# the air) lands (turn._with_flight_time): late, so that the body is nearly in its verified
# target posture when the contact is created; a move whose flight does not fit in this share
# of it slows until it does. It came with the rule that such a target's COM is held by the
# stance alone, measured together with it; no measurement of 0.85 against other shares is
# recorded.
LATE_TOUCHDOWN = 0.85
# Peak over average speed of the minimum-jerk swing law (planner.wholebody.motion's swing
# curves): 15/8, a property of the law, not a choice.
MIN_JERK_PEAK = 1.875

# ---- game options (planner.game.engine)
# The defaults of engine.default_options (option names in lower case); a game may set any of
# them within engine's ranges.
# m between neighbouring dot centres, rows and columns: HyQ's standing stance is 0.74 x 0.65 m,
# i.e. two pitches each way within 4 cm per foot, so it starts on a 2 x 2 block of dots two
# apart; Talos's two feet stand on two neighbouring colours (0.36 m apart).
DEFAULT_SPACING = 0.36
# m, radius of a dot: Talos's sole (20 x 13 cm, half diagonal 0.119 m) fits inside a 0.13 m
# disc; dots 0.36 apart with r = 0.13 leave a 10 cm gap, so one foot never overlaps two dots.
DEFAULT_DOT_RADIUS = 0.13
# m of floor around the printed mat that counts as mat for falls (a knee touching the floor
# next to the mat is a fall as well). No reason is recorded for 1 m: a wider margin is more
# floor where a body part down is seen, at the cost of a larger collision box.
DEFAULT_FLOOR_MARGIN = 1.0
# The paper's variant (a spin may say "lift") is off: the board game's rules by default.
DEFAULT_LIFT_SPINS = False
# Chance that a draw says "lift" when lift_spins is on. No reason is recorded; it trades
# lifts against placements in a game with lifting.
DEFAULT_LIFT_PROBABILITY = 0.25
# m: depth of the static, reachable COM region the remaining contacts must offer for a lift
# to be drawn; above 0 so that a region of zero width (two point feet: a segment) is not a
# stance. Equal to COM_MARGIN (the depth a transition point is asked for in that region);
# not measured.
DEFAULT_LIFT_MARGIN = 0.03
# Draws after the first one before the player falls: 10 of the 15 other (effector, colour)
# pairs of a four-limbed player: measured on six seeded Talos-HyQ games, 5 respins gave a
# median of 8 turns before a fall, 10 gave 30 (the cap), 15 the same games as 10.
DEFAULT_MAX_RESPINS = 10
# Dots of the drawn colour tried for a whole-body posture, per draw. No reason is recorded;
# with max_respins it sets a turn's CPU (max_candidates * (1 + max_respins) postures at most,
# README: --posture-budget), against the chance that a later dot of the colour works.
DEFAULT_MAX_CANDIDATES = 3
# m: height of the column above a dot that the other player blocks: its feet, shins, hands
# near the mat and a quadruped's trunk, not an arm or a chest high over the dot, which a limb
# may reach under (the board game forbids only a dot another limb is on; the posture and the
# motion keep their clearance from the other player either way). Measured on the bench's games
# (6 Talos-HyQ and 4 ANYmal-HyQ seeded games of 30 turns): 2.0 -> 0.5 m took spins.valid from
# 47.2 to 56.3 % (ANYmal-HyQ 63.5 to 64.9 %), every physics figure unchanged (all frames valid);
# 0.2 m gave 57.4 % with one more game ended early by a fall.
DEFAULT_BLOCK_HEIGHT = 0.5
# m: minimum distance a target posture keeps from the other player (turn._solve_posture).
# No reason is recorded; more keeps the bodies apart against what happens between postures,
# at the cost of postures (and dots) refused.
DEFAULT_CLEARANCE = 0.01
# Frames per second of the generated motions (the service streams them at this rate). No
# reason is recorded; the per-frame IK runs at the characters' [motion] ik_rate and the
# frames in between are interpolated, so more frames are smoother and cost more per turn
# (README: --frame-budget, motion_rate / speed).
DEFAULT_MOTION_RATE = 50
# Speed factor of the motions' time law: 1, the law at its nominal pace.
DEFAULT_SPEED = 1.0

# ---- engine (planner.game.engine)
# A seed is an integer in [0, SEED_BOUND): a signed 64-bit integer. No reason is recorded;
# the service's request body (server/api.py) takes its bound from here.
SEED_BOUND = 2**63

# ---- scripted games (planner.game.scripted)
# Turns of `twister play` unless a player falls first. No reason is recorded; it trades a
# game long enough to see it develop against the time it takes.
SCRIPTED_TURNS = 20
# Quantile of the turns' total time that a game's summary reports as turn_ms_p95 (the name
# says 95 %): how slow the slow turns are, not the single slowest.
SLOW_TURN_QUANTILE = 0.95

# ---- exhaustive planner (planner.game.exhaustive)
# The offline search for one draw is bounded by these counts, never by a clock, so it is
# deterministic. No reason is recorded for any of the values; each trades how hard a draw is
# searched against the time one search takes (offline).
# Gauss-Newton iterations per posture (the game: POSTURE_ITERATIONS).
EXHAUSTIVE_ITERATIONS = 150
# Contact positions on the dot's play circle, besides home and centre.
POSITIONS_ON_CIRCLE = 4
# Randomly perturbed posture seeds per position.
PERTURBATIONS = 2
# rad: standard deviation of the joint perturbation.
PERTURBATION_RAD = 0.15
# Largest |dq| (rad, m for prismatic joints) under which two goal postures are one, so the
# motion is tried once.
SAME_POSTURE = 1e-3
# m: contact positions on one dot closer than this are one (tried once; the game's second
# position on a dot too, see turn.plan_targets).
POSITION_GAP = 5e-3
# m added to the limb-length bound (foot spheres, round-off), so that the bound stays sound
# (contact_planner.out_of_reach: the exhaustive planner's proof of "out of reach", the game's
# limit for dots beyond the polytopes).
REACH_SLACK = 0.05
