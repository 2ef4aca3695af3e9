"""The whole-body part: collision scenes, inverse kinematics and the motion that tracks a
COM trajectory. Depends on planner.centroidal and the base modules."""
