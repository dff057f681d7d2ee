"""drake-constrained: redundant arms tracking a path under a holonomic constraint.

The maths lives in :mod:`.kinematics`, :mod:`.constraint` and :mod:`.indices`;
the robot in :mod:`.robot`; controllers in :mod:`.controllers`; the Drake diagram
in :mod:`.simulation`; the command line in :mod:`.cli`.
"""

from drake_constrained.errors import DrakeConstrainedError, ValidationError

__all__ = ["DrakeConstrainedError", "ValidationError", "__version__"]
__version__ = "0.1.0"
