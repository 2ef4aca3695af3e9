"""The game: the mat, the contact planner, one turn (posture, 2PAC, motion), the engine
that plays turns, scripted play and the exhaustive planner. Depends on the layers below."""
