"""Tuning values of the whole-body stage, each with its unit and why it is what it is.

One home per stage: `planner.centroidal.settings` holds the centroidal plan's,
`planner.game.settings` the game's; values a character may override live in its TOML
(`[ik]`, `[motion]`, `[collision]`) with the defaults here.
"""
from __future__ import annotations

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
COM_TOLERANCE = 0.02          # m, horizontal
COM_HEIGHT_TOLERANCE = 0.05   # m, vertical: the height is the posture's to adjust (a lifted
#                               leg raises the COM)
DRIFT_TOLERANCE = 1e-3        # m
TOUCHDOWN_TOLERANCE = 5e-3    # m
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
MAX_OUTSIDE = 1e-3            # m
