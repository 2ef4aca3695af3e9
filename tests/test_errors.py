"""planner.errors: every planner outcome is a PlannerOutcome, and keeps the base its callers
catch (a ValueError where it was one; OutsidePolytope deliberately not)."""
from __future__ import annotations

import pytest

from planner.centroidal.trajectory import OutsidePolytope, SwingInvalid
from planner.centroidal.transition import TransitionInfeasible
from planner.errors import PlannerOutcome
from planner.game.engine import GameInputError, MoveInfeasible
from planner.game.turn import StartError


@pytest.mark.parametrize("exc, value_error", [
    (TransitionInfeasible("no point", "infeasible"), True), (SwingInvalid("no swing"), True),
    (OutsidePolytope("outside"), False), (StartError("no stance"), False),
    (MoveInfeasible("dot", "no solution"), True)])
def test_planner_outcomes_share_one_base_and_keep_theirs(exc, value_error):
    assert isinstance(exc, PlannerOutcome)
    assert isinstance(exc, ValueError) is value_error


def test_bad_input_is_not_an_outcome():
    assert not isinstance(GameInputError("dot", "no such dot"), PlannerOutcome)
