"""The planner's outcomes as exception types: a stage that finds no solution raises a
subclass of PlannerOutcome (an answer for the caller to report or remedy, not a bug). Each
keeps the base it had (a ValueError where callers catch ValueError), so that existing
handlers see what they saw.

- planner.centroidal.transition.TransitionInfeasible: no transition point (QP (6), (13));
- planner.centroidal.trajectory.OutsidePolytope: a 2PAC control point outside its window's
  kinematic polytope;
- planner.centroidal.trajectory.SwingInvalid: no swing interval keeps the COM in balance;
- planner.game.turn.StartError: a character cannot stand on its start dots;
- planner.game.engine.MoveInfeasible: a chosen move has no solution (also a GameInputError).
"""


class PlannerOutcome(Exception):
    """A planning step has no solution: an outcome to report, not a failure of the code."""
