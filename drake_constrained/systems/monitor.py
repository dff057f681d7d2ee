"""The monitor: the run's metrics from the joint angles (p_e, w_k, w_r, f) and its
constraint's velocity residuals from the logged commands."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.maths._compiled_indices import world_metrics, world_run_series
from drake_constrained.maths.indices import constrained_jacobian, manipulability
from drake_constrained.systems.controllers import ControlProblem


class Monitor(LeafSystem):
    """Computes the run's metrics from theta.

    Input port ``theta`` (n) [rad] (attribute ``theta_input``). Output ``metrics``
    (5 + m): [p_e (3) in W [m], w_k [m^3], w_r [m^3], f (m) [m]] with f the
    holonomic residual (zeros for the ``body`` kind). Computed from its inputs, only
    when pulled: :func:`~drake_constrained.simulation.simulate` pulls nothing per
    step (the divergence watch does, where a run has one). It computes a run's
    metrics from the logged theta (:meth:`fill`: the monitor only observes, nothing
    it computes feeds back, so the numbers are those a logger of the port would
    hold), at the run's end or stretch by stretch as the stop's screen reads them
    (:func:`~drake_constrained.systems.divergence.advance_screened`).

    For the ``plane`` and ``point`` kinds all of it is compiled
    (:func:`~drake_constrained.maths._compiled_indices.world_metrics` at one theta;
    :func:`~drake_constrained.maths._compiled_indices.world_run_series` over a run,
    the chain once a sample for the metrics and the velocity residual): the same
    numbers as Drake's kinematics and the numpy indices to round-off (tests). Other
    kinds take Drake's kinematics and the numpy indices.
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

    @property
    def compiled(self) -> bool:
        """Whether the kind has the compiled chain (``plane``, ``point``)."""
        return self._chain_arguments is not None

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

    def fill(
        self,
        theta: np.ndarray,
        theta_dot_d: np.ndarray,
        start: int,
        residual_start: int,
        metrics: np.ndarray,
        residual: np.ndarray,
    ) -> None:
        """Rows ``start`` on of a run's ``metrics`` (>= S, 5 + m) (:meth:`values`
        at each row of ``theta`` (S, n) [rad]) and rows ``residual_start`` on of its
        ``residual`` (>= C, m): A(theta_s) theta_dot_d[s][:k] [m/s] for the rows of
        ``theta_dot_d`` (C <= S, n) [rad/s], the command held from t_s."""
        arguments = self._chain_arguments
        if arguments is not None:
            # Writable C-ordered copies: a logger's data is read-only and
            # transposed, each another signature to compile.
            world_run_series(
                np.array(theta, dtype=float, order="C"),
                np.array(theta_dot_d, dtype=float, order="C"),
                start,
                residual_start,
                *arguments,
                False,
                1,
                metrics,
                residual,
            )
            return
        problem = self._problem
        k = problem.arm.k
        for s in range(start, len(theta)):
            metrics[s] = self.values(theta[s])
        for s in range(residual_start, len(theta_dot_d)):
            q, qd = theta[s], theta_dot_d[s]
            residual[s] = problem.constraint.jacobian(problem.kinematics.at(q)) @ qd[:k]

    def predicted_residuals(
        self, theta: np.ndarray, theta_dot_d: np.ndarray, period: float
    ) -> np.ndarray | None:
        """For the ``body`` kind A(theta_n + T theta_dot_d[n]) theta_dot_d[n][:k]
        [m/s] (N, m) over a run's logs, ``theta`` (N + 1, n) [rad] and
        ``theta_dot_d`` (N, n) [rad/s], at the configuration the step is predicted to
        reach (T = ``period`` [s]); ``None`` for the holonomic kinds."""
        problem = self._problem
        constraint = problem.constraint
        if constraint.holonomic:
            return None
        k = problem.arm.k
        return np.array(
            [
                constraint.jacobian(problem.kinematics.at(q + period * qd)) @ qd[:k]
                for q, qd in zip(theta[:-1], theta_dot_d, strict=True)
            ]
        ).reshape(len(theta_dot_d), self.m)

    def first_may_stop(
        self,
        metrics: np.ndarray,
        p_d: np.ndarray,
        start: int,
        error_bound: float,
        residual_bound: float,
    ) -> int | None:
        """The first row s >= ``start`` of a run's ``metrics`` (S, 5 + m) and ``p_d``
        (S, 3) [m] where the divergence check could fail: a value not finite,
        |p_d - p_e| above ``error_bound`` (with a 1e-9 relative margin: the check
        rounds the distance otherwise) or max |f| above ``residual_bound`` [m]
        (``inf``: not checked); ``None`` where none could."""
        rows, targets = metrics[start:], p_d[start : len(metrics)]
        if not len(rows):
            return None
        gap = targets - rows[:, :3]
        margin = error_bound * (1.0 - 1e-9)
        worst = np.abs(rows[:, 5:]).max(axis=1) if self.m else np.zeros(len(rows))
        suspect = (
            ~np.isfinite(np.abs(rows).sum(axis=1) + np.abs(targets).sum(axis=1))
            | (np.einsum("ij,ij->i", gap, gap) > margin * margin)
            | (worst > residual_bound)
        )
        hits = np.flatnonzero(suspect)
        return int(start + hits[0]) if hits.size else None
