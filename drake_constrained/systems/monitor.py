"""The monitor: what the loggers record, from the joint angles."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.maths._compiled_indices import world_metrics
from drake_constrained.maths.indices import constrained_jacobian, manipulability
from drake_constrained.systems.controllers import ControlProblem


class Monitor(LeafSystem):
    """Computes what the loggers record from theta.

    Input port ``theta`` (n) [rad] (attribute ``theta_input``). Output ``metrics``
    (5 + m): [p_e (3) in W [m], w_k [m^3], w_r [m^3], f (m) [m]] with f the
    holonomic residual (zeros for the ``body`` kind). Computed from its inputs:
    only the loggers pull it, once per period.

    For the ``plane`` and ``point`` kinds all of it is one compiled call
    (:func:`~drake_constrained.maths._compiled_indices.world_metrics`: the compiled
    chain and index kernels): the same numbers as Drake's kinematics and the numpy
    indices to round-off (tests), in ~1/10 of the time, which was over half of a
    simulation's time outside the controller (``benchmarks/README.md``). Other kinds
    take Drake's kinematics and the numpy indices. The monitor only observes: nothing
    it computes feeds back into the loop.
    """

    def __init__(self, problem: ControlProblem):
        super().__init__()
        self.set_name("monitor")
        self._problem = problem
        self.m = problem.constraint.m
        constraint = problem.constraint
        chain = problem.chain if constraint.world_directions else None
        #: world_metrics' constant arguments, gathered once (the call is per step).
        self._world_arguments = (
            None
            if chain is None
            else (
                *chain,  # R_pre, p_pre, axes, k, p_KC: the kernels' order
                constraint.D_W_contiguous,
                constraint.p_WC0,
                False,
                1,
            )
        )
        self.theta_input = self.DeclareVectorInputPort("theta", problem.arm.n)
        self.metrics_output = self.DeclareVectorOutputPort("metrics", 5 + self.m, self._calc)

    def _calc(self, context, output):
        theta = self.theta_input.Eval(context)
        values = np.empty(5 + self.m)
        arguments = self._world_arguments
        if arguments is not None:
            world_metrics(np.ascontiguousarray(theta, dtype=float), *arguments, values)
            output.SetFromVector(values)
            return
        problem = self._problem
        constraint = problem.constraint
        cfg = problem.kinematics.at(theta)
        values[:3] = cfg.p_WE
        values[3] = manipulability(cfg.J_kp)
        values[4] = manipulability(constrained_jacobian(cfg, constraint).J_rp)
        values[5:] = constraint.residual(cfg)
        output.SetFromVector(values)
