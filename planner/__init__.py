"""twister planner: 2PAC centre-of-mass trajectories and whole-body motion for Twister turns."""
