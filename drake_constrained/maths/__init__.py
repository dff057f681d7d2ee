"""The maths, free of Drake systems: the arm, its kinematics evaluated once per
configuration, the holonomic constraint, the manipulability indices and their gradients,
the desired path. Its one file reading is :func:`~drake_constrained.maths.robot.load_arm`'s
model, through :mod:`drake_constrained.model_files` (packages, meshes Drake cannot show),
which lives outside maths for that reason; nothing here writes a file."""
