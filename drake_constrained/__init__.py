"""drake-constrained: redundant arms tracking a path under a holonomic constraint.

The folders show the architecture: :mod:`.maths` (the arm, kinematics, the
constraint, the indices), :mod:`.systems` (the Drake ``LeafSystem``s: trajectory
source, controllers, internal loops, monitor, MeshCat), :mod:`.studies` (sweeps,
Pareto fronts, maps, stability, the report) and :mod:`.figures`. The closed loop is
wired in :mod:`.simulation`, scenarios are data in :mod:`.scenario`, and the
command line is :mod:`.cli` over :mod:`.commands`.
"""

from drake_constrained.errors import DrakeConstrainedError, ValidationError

__all__ = ["DrakeConstrainedError", "ValidationError", "__version__"]
__version__ = "0.1.0"
