"""The maths, free of Drake systems and I/O: the arm, its kinematics evaluated once per
configuration, the holonomic constraint, the manipulability indices and their gradients."""
