"""The monitor: what the loggers record, from the joint angles."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.maths.indices import constrained_jacobian, manipulability
from drake_constrained.systems.controllers import ControlProblem


class Monitor(LeafSystem):
    """Computes what the loggers record from theta.

    Input port ``theta`` (n) [rad] (attribute ``theta_input``). Output ``metrics``
    (5 + m): [p_e (3) in W [m], w_k [m^3], w_r [m^3], f (m) [m]] with f the
    holonomic residual (zeros for the ``body`` kind). Computed from its inputs:
    only the loggers pull it, once per period.
    """

    def __init__(self, problem: ControlProblem):
        super().__init__()
        self.set_name("monitor")
        self._problem = problem
        self.m = problem.constraint.m
        self.theta_input = self.DeclareVectorInputPort("theta", problem.arm.n)
        self.metrics_output = self.DeclareVectorOutputPort("metrics", 5 + self.m,
                                                           self._calc)

    def _calc(self, context, output):
        problem = self._problem
        cfg = problem.kinematics.at(self.theta_input.Eval(context))
        cj = constrained_jacobian(cfg, problem.constraint)
        values = np.empty(5 + self.m)
        values[:3] = cfg.p_WE
        values[3] = manipulability(cfg.J_kp)
        values[4] = manipulability(cj.J_rp)
        values[5:] = problem.constraint.residual(cfg)
        output.SetFromVector(values)
