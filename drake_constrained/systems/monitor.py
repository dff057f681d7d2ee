"""The monitor: the run's metrics from the joint angles (p_e, w_k, w_r, f)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.maths._compiled_indices import (
    world_first_may_stop,
    world_may_stop,
    world_metrics,
    world_metrics_series,
    world_velocity_residuals,
)
from drake_constrained.maths.indices import constrained_jacobian, manipulability
from drake_constrained.systems.controllers import ControlProblem


class Monitor(LeafSystem):
    """Computes the run's metrics from theta.

    Input port ``theta`` (n) [rad] (attribute ``theta_input``). Output ``metrics``
    (5 + m): [p_e (3) in W [m], w_k [m^3], w_r [m^3], f (m) [m]] with f the
    holonomic residual (zeros for the ``body`` kind). Computed from its inputs, only
    when pulled: :func:`~drake_constrained.simulation.simulate` pulls nothing per
    step. It computes a run's metrics once at its end from the logged theta
    (:meth:`series`: the monitor only observes, nothing it computes feeds back, so
    the numbers are those a logger of the port would hold), and the divergence
    watch asks :meth:`may_stop` at each control sample.

    For the ``plane`` and ``point`` kinds all of it is compiled
    (:func:`~drake_constrained.maths._compiled_indices.world_metrics`: the compiled
    chain and index kernels; :func:`~drake_constrained.maths._compiled_indices.
    world_metrics_series` over a run): the same numbers as Drake's kinematics and
    the numpy indices to round-off (tests). Other kinds take Drake's kinematics and
    the numpy indices.
    """

    def __init__(self, problem: ControlProblem):
        super().__init__()
        self.set_name("monitor")
        self._problem = problem
        self.m = problem.constraint.m
        constraint = problem.constraint
        chain = problem.chain if constraint.world_directions else None
        #: The kernels' constant arguments, gathered once: the chain, D_W, p_WC0.
        self._chain_arguments = (
            None
            if chain is None
            else (
                *chain,  # R_pre, p_pre, axes, k, p_KC: the kernels' order
                constraint.D_W_contiguous,
                constraint.p_WC0,
            )
        )
        self.theta_input = self.DeclareVectorInputPort("theta", problem.arm.n)
        self.metrics_output = self.DeclareVectorOutputPort("metrics", 5 + self.m, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(self.values(self.theta_input.Eval(context)))

    def values(self, theta: np.ndarray) -> np.ndarray:
        """The metrics (5 + m) at ``theta`` (n) [rad]: what the port outputs."""
        values = np.empty(5 + self.m)
        arguments = self._chain_arguments
        if arguments is not None:
            world_metrics(np.ascontiguousarray(theta, dtype=float), *arguments, False, 1, values)
            return values
        problem = self._problem
        constraint = problem.constraint
        cfg = problem.kinematics.at(theta)
        values[:3] = cfg.p_WE
        values[3] = manipulability(cfg.J_kp)
        values[4] = manipulability(constrained_jacobian(cfg, constraint).J_rp)
        values[5:] = constraint.residual(cfg)
        return values

    def series(self, theta: np.ndarray) -> np.ndarray:
        """The metrics (S, 5 + m) at each row of ``theta`` (S, n) [rad]: :meth:`values`
        row by row (one compiled call for the plane and point kinds)."""
        arguments = self._chain_arguments
        if arguments is None:
            return np.array([self.values(q) for q in theta]).reshape(len(theta), 5 + self.m)
        out = np.empty((len(theta), 5 + self.m))
        # A writable C-ordered copy: a logger's data is read-only and transposed,
        # each another signature to compile.
        world_metrics_series(np.array(theta, dtype=float, order="C"), *arguments, False, 1, out)
        return out

    def may_stop(
        self, theta: np.ndarray, p_d: np.ndarray, error_bound: float, residual_bound: float
    ) -> bool:
        """Whether the divergence check (:class:`~drake_constrained.systems.divergence.
        DivergenceStop`) could fail at ``theta`` [rad] with the target ``p_d`` [m]:
        a non-finite value, |p_d - p_e| > ``error_bound`` or max |f| >
        ``residual_bound`` [m] (``inf``: unchecked), from the compiled chain's
        positions alone (the indices' singular values are finite where the chain
        is); always ``True`` for the kinds without the compiled chain. ``False``
        means it passes, ``True`` that :meth:`values` must decide."""
        arguments = self._chain_arguments
        if arguments is None:
            return True
        return world_may_stop(theta, p_d, *arguments, error_bound, residual_bound)

    @property
    def screens(self) -> bool:
        """Whether :meth:`may_stop` and :meth:`first_may_stop` screen (the kinds with
        the compiled chain) rather than always answer ``True``."""
        return self._chain_arguments is not None

    def first_may_stop(
        self,
        theta: np.ndarray,
        p_d: np.ndarray,
        start: int,
        error_bound: float,
        residual_bound: float,
    ) -> int | None:
        """The first sample s >= ``start`` of the series ``theta`` (S, n) [rad] and
        ``p_d`` (S, 3) [m] where :meth:`may_stop` is ``True``, or ``None``: one
        compiled call over the samples."""
        arguments = self._chain_arguments
        if arguments is None:
            return start if start < len(theta) else None
        s = world_first_may_stop(
            np.array(theta, dtype=float, order="C"),
            np.array(p_d, dtype=float, order="C"),
            start,
            *arguments,
            error_bound,
            residual_bound,
        )
        return None if s < 0 else int(s)

    def velocity_residuals(
        self, theta: np.ndarray, theta_dot_d: np.ndarray, period: float
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """A(theta_n) theta_dot_d[n][:k] [m/s] (N, m) over a run's logs, ``theta``
        (N + 1, n) [rad] and ``theta_dot_d`` (N, n) [rad/s]; for the ``body`` kind
        also A(theta_n + T theta_dot_d[n]) theta_dot_d[n][:k] at the configuration
        the step is predicted to reach (T = ``period`` [s]), else ``None``."""
        problem = self._problem
        constraint = problem.constraint
        k, m = problem.arm.k, self.m
        if self._chain_arguments is not None:
            # One compiled pass over the run (Drake's kinematics per sample took
            # longer than the rest of the summary). Writable copies: the logs are
            # read-only, and a read-only array is another signature to compile.
            residual = np.empty((len(theta_dot_d), m))
            world_velocity_residuals(
                np.array(theta), np.array(theta_dot_d), *self._chain_arguments[:-1], residual
            )
        else:
            residual = np.array(
                [
                    constraint.jacobian(problem.kinematics.at(q)) @ qd[:k]
                    for q, qd in zip(theta[:-1], theta_dot_d, strict=True)
                ]
            ).reshape(len(theta_dot_d), m)
        if constraint.holonomic:
            return residual, None
        predicted = np.array(
            [
                constraint.jacobian(problem.kinematics.at(q + period * qd)) @ qd[:k]
                for q, qd in zip(theta[:-1], theta_dot_d, strict=True)
            ]
        ).reshape(len(theta_dot_d), m)
        return residual, predicted
