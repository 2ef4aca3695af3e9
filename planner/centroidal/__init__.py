"""The centroidal part of 2PAC: contacts, their equilibrium regions (eq (1)), the kinematic
constraints, transition points (QP (6), (13)), Bezier curves and the COM trajectory, its
validation. Depends on planner.characters and planner.solvers only."""
