"""The per-step problem of eqs. 33-42, stated once: what every optimising law reads.

One control step from theta(t) [rad], its command x = theta_dot [rad/s] held over
the period T [s] (theta~ = theta_0 + T' x: theta_0 = theta and T' = T with the ideal
loop, or where the dynamic loop's servo takes the arm, :class:`~drake_constrained.
laws.problem.ServoLag`), is

    minimise    s (-a_k w_k - a_r w_r)(theta~) + rho |x|^2                    (38)
    subject to  the tube: lower <= p_e(theta~) <= upper, per axis, in W [m]    (39)
                the constraint rows at theta~                                 (40)
                the box: lower <= x <= upper [rad/s]                       (41, 42)

with a_k = alpha / s_k, a_r = (1 - alpha) / s_r (s_k = s_r = 1: the paper's
problem; :func:`~drake_constrained.laws.problem.index_scales` otherwise). Its parts,
each built once per controller from its settings and evaluated per step:

- :class:`StepBox`: eqs. 41-42 (:func:`~drake_constrained.laws.problem.step_box`),
  behind a rate-limited servo also cut to brake before the joint limits and to
  |x - previous| <= a_max T (:func:`~drake_constrained.laws.problem.braking_box`,
  :func:`~drake_constrained.laws.problem.rate_limited_box`; those two as one
  compiled call, :func:`~drake_constrained.maths.step_terms.braking_rate_limit`,
  their numbers); a numpy evaluation (:meth:`StepBox.bounds`) and a compiled one
  into buffers for the plain box (:meth:`StepBox.bounds_into`,
  :func:`~drake_constrained.maths.step_terms.step_box`), the same numbers;
- :class:`Tube`: p_d(t+T) +- delta, with the look-ahead tau behind the servo
  (:func:`~drake_constrained.laws.problem.lookahead_tube`), as position bounds on
  p_e(theta~) [m] (the SQP) or as velocity rows on Jv_WE x [m/s] (the QP);
- :class:`StepObjective`: alpha, the index scales, s, rho and the kink branch, with
  the weights each law multiplies the indices by;
- :attr:`StepProblem.world_directions`: whether the constraint's directions are
  fixed in W (``plane``, ``point``), which is where the compiled evaluations
  (:mod:`~drake_constrained.maths.step_sqp`, :mod:`~drake_constrained.maths.step_qp`)
  apply; the one switch every law reads.

A knot of a horizon program is the same problem without a previous command
(``previous=None``: the plain box) and with its own p_d. Free of Drake's systems
framework and of I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from drake_constrained.laws.problem import (
    ControlProblem,
    IndexScales,
    braking_box,
)
from drake_constrained.maths import step_terms
from drake_constrained.maths.robot import Arm


@dataclass(frozen=True)
class StepBox:
    """Eqs. 41-42 for one arm and period.

    Attributes:
        arm: the arm (its joint limits [rad]).
        period: T [s].
        speed_limit: (n,) |x_i| bound [rad/s] (eq. 42).
        acceleration_bound: a_max [rad/s^2] of the rate limit |x - previous| <=
            a_max T and of the braking cut (inf: neither).
        lead: the servo's lead G [s] (0: the ideal loop), which delays braking.
    """

    arm: Arm
    period: float
    speed_limit: np.ndarray
    acceleration_bound: float = np.inf
    lead: float = 0.0

    @property
    def rate_limited(self) -> bool:
        """Whether a previous command limits the box (a finite a_max)."""
        return bool(np.isfinite(self.acceleration_bound))

    @property
    def braking_delay(self) -> float:
        """T plus the servo's lead G [s]: how long before a slower command shows."""
        return self.period + self.lead

    def bounds(
        self, theta: np.ndarray, period: float | None = None, previous: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """(lower, upper [rad/s], empty) at theta [rad] over ``period`` (default T).

        ``empty``: the joint-limit box is empty (theta outside a limit by more than
        v T); ``lower`` is then cut to ``upper`` in those joints, the point of its
        upper bounds (a bounding box needs lower <= upper). With a ``previous``
        command [rad/s] and a finite a_max, the box is cut to brake before the
        limits and rate-limited around ``previous``.
        """
        T = self.period if period is None else period
        # step_box, its emptiness and the cut as one compiled call (their numbers).
        lower, upper = np.empty(theta.size), np.empty(theta.size)
        empty = step_terms.step_box(
            np.ascontiguousarray(theta, dtype=float),
            self.arm.q_lower,
            self.arm.q_upper,
            self.speed_limit,
            float(T),
            lower,
            upper,
        )
        if previous is not None and self.rate_limited:
            self._brake_and_rate_limit(theta, previous, lower, upper)
        return lower, upper, empty

    def limit(
        self, theta: np.ndarray, lower: np.ndarray, upper: np.ndarray, previous: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """An unempty box [lower, upper] at theta cut to brake and rate-limited as in
        :meth:`bounds` (unchanged without ``previous`` or a finite a_max)."""
        if previous is None or not self.rate_limited:
            return lower, upper
        lower, upper = np.array(lower, dtype=float), np.array(upper, dtype=float)
        self._brake_and_rate_limit(theta, previous, lower, upper)
        return lower, upper

    def _brake_and_rate_limit(self, theta, previous, lower, upper) -> None:
        # braking_box then rate_limited_box (laws/problem.py) in one compiled call,
        # in place: their numbers, without numpy's per-call cost on the servo's path.
        step_terms.braking_rate_limit(
            np.ascontiguousarray(theta, dtype=float),
            self.arm.q_lower,
            self.arm.q_upper,
            float(self.acceleration_bound),
            float(self.braking_delay),
            np.ascontiguousarray(previous, dtype=float),
            float(self.acceleration_bound * self.period),
            lower,
            upper,
        )

    def position_bounds(self, neighbour: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 41-42 on a configuration [rad] one step from ``neighbour`` [rad] (a
        knot of the horizon program next to a fixed one): theta^- <= theta <=
        theta^+ and |theta - neighbour| <= T v per joint."""
        step = self.period * self.speed_limit
        return (
            np.maximum(self.arm.q_lower, neighbour - step),
            np.minimum(self.arm.q_upper, neighbour + step),
        )

    def braking_bounds(self, theta: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
        """The box at theta [rad] over ``period`` [s] cut to brake before the joint
        limits but not rate-limited: the step box where the servo's torque rows
        (:mod:`~drake_constrained.laws.servo_torque`) bound the change of command
        instead, for a step the rate limit leaves empty."""
        lower, upper, _ = self.bounds(theta, period)
        if not self.rate_limited:
            return lower, upper
        return braking_box(
            self.arm, theta, lower, upper, self.acceleration_bound, self.braking_delay
        )

    def bounds_into(self, theta: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        """The plain box over T (no rate limit, no lag) into ``lower``, ``upper`` by
        one compiled call, the numbers of :meth:`bounds`."""
        step_terms.step_box(
            theta, self.arm.q_lower, self.arm.q_upper, self.speed_limit, self.period, lower, upper
        )


@dataclass(frozen=True)
class Tube:
    """Eq. 39: p_e(theta~) within p_d(t+T) +- ``delta`` [m] per axis of W, and with
    the look-ahead tau = ``lookahead`` [s] > 0 also the tube tau later
    (:func:`~drake_constrained.laws.problem.lookahead_tube`)."""

    delta: float
    lookahead: float = 0.0

    def plain(self, p_d_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) [m]: p_d(t+T) -+ delta, no look-ahead."""
        return p_d_next - self.delta, p_d_next + self.delta

    def position_bounds(
        self,
        p_e0: np.ndarray | None,
        p_d_next: np.ndarray,
        p_d_dot: np.ndarray,
        period: float,
        p_d_ahead: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) [m] on p_e(theta~): :meth:`plain`, or with the look-ahead
        from p_e0 = p_e(theta_0) [m] over T' = ``period`` [s] (aimed at
        ``p_d_ahead`` = p_d(t + T + tau) from the path's preview if given)."""
        if self.lookahead > 0.0:
            return self._lookahead_tube(p_e0, p_d_next, p_d_dot, period, p_d_ahead)
        return self.plain(p_d_next)

    def _lookahead_tube(self, p_e0, p_d_next, p_d_dot, period, p_d_ahead):
        # lookahead_tube (laws/problem.py) as one compiled call: its numbers.
        lo, hi = np.empty(3), np.empty(3)
        aimed = p_d_ahead is not None
        step_terms.lookahead_tube_into(
            np.ascontiguousarray(p_e0, dtype=float),
            np.ascontiguousarray(p_d_next, dtype=float),
            np.ascontiguousarray(p_d_dot, dtype=float),
            np.ascontiguousarray(p_d_ahead if aimed else p_d_next, dtype=float),
            aimed,
            float(self.delta),
            float(period),
            float(self.lookahead),
            lo,
            hi,
        )
        return lo, hi

    def velocity_rows(
        self,
        p_e0: np.ndarray,
        p_d_next: np.ndarray,
        p_d_dot: np.ndarray,
        period: float,
        p_d_ahead: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) [m/s] on Jv_WE x: the tube linearised at p_e0 = p_e(theta_0)
        and divided by T' = ``period`` (the QP's rows (39'))."""
        if self.lookahead > 0.0:
            lo, hi = self._lookahead_tube(p_e0, p_d_next, p_d_dot, period, p_d_ahead)
            return (lo - p_e0) / period, (hi - p_e0) / period
        centre, slack = (p_d_next - p_e0) / period, self.delta / period
        return centre - slack, centre + slack


@dataclass(frozen=True)
class StepObjective:
    """Eq. 38's weights: alpha in [0, 1], the index scales (s_k, s_r) [m^3], the
    common factor s = ``scale``, the regulariser rho and the kink branch."""

    alpha: float
    scales: IndexScales = field(default_factory=lambda: IndexScales(1.0, 1.0))
    scale: float = 1000.0
    regularization: float = 1e-4
    kink_branch: int = 1

    @property
    def index_weights(self) -> tuple[float, float]:
        """(a_k, a_r) = (alpha / s_k, (1 - alpha) / s_r): the weighted index the QP
        and the horizon program ascend [1/m^3 per m^3]."""
        return self.alpha / self.scales.w_k, (1.0 - self.alpha) / self.scales.w_r

    @property
    def minimised_weights(self) -> tuple[float, float]:
        """(-s alpha / s_k, -s (1 - alpha) / s_r): the weights of w_k, w_r in the
        minimised objective (the SQP's)."""
        return (
            -self.scale * self.alpha / self.scales.w_k,
            -self.scale * (1.0 - self.alpha) / self.scales.w_r,
        )

    def with_alpha(self, alpha: float) -> StepObjective:
        return replace(self, alpha=float(alpha))


@dataclass(frozen=True)
class StepProblem:
    """Eqs. 33-42 for one controller: the problem, its box, tube and objective
    (module docstring). Built once; :func:`dataclasses.replace` gives the variant
    behind the servo or at another alpha (settings, made before a run)."""

    problem: ControlProblem
    box: StepBox
    tube: Tube
    objective: StepObjective

    @classmethod
    def create(
        cls,
        problem: ControlProblem,
        period: float,
        speed_limit: np.ndarray,
        delta: float,
        objective: StepObjective,
        acceleration_bound: float = np.inf,
    ) -> StepProblem:
        return cls(
            problem,
            StepBox(problem.arm, period, speed_limit, acceleration_bound),
            Tube(delta),
            objective,
        )

    @property
    def period(self) -> float:
        """T [s]."""
        return self.box.period

    @property
    def world_directions(self) -> bool:
        """The constraint's directions are fixed in W (``plane``, ``point``): the
        compiled evaluations apply."""
        return bool(self.problem.constraint.world_directions)

    def behind_servo(self, lead: float, lookahead: float) -> StepProblem:
        """The problem behind the dynamic loop's servo: braking delayed by its lead
        G [s], and the tube's look-ahead tau [s] (0: none)."""
        return replace(
            self,
            box=replace(self.box, lead=float(lead)),
            tube=replace(self.tube, lookahead=float(lookahead)),
        )

    def with_alpha(self, alpha: float) -> StepProblem:
        return replace(self, objective=self.objective.with_alpha(alpha))


def _setting(part: str, name: str, doc: str) -> property:
    """A read-only attribute: ``step_problem.<part>.<name>``."""
    return property(lambda self: getattr(getattr(self.step_problem, part), name), doc=doc)


class StepProblemView:
    """Read-only attributes of a :class:`StepProblem` held as ``step_problem`` (the
    laws and their Drake shells name the same settings the same way)."""

    step_problem: StepProblem

    alpha = _setting("objective", "alpha", "alpha, the weight of w_k against w_r in [0, 1].")
    delta = _setting("tube", "delta", "The tube's half-width per axis [m].")
    lookahead = _setting(
        "tube", "lookahead", "tau [s] of the look-ahead tube behind the servo (0: none)."
    )
    speed_limit = _setting("box", "speed_limit", "|theta_dot_i| bound per joint [rad/s] (eq. 42).")
    acceleration_bound = _setting(
        "box",
        "acceleration_bound",
        "Per-joint bound a_max on the command's change "
        "per step over T [rad/s^2] (inf: none), the rate limit of the step box.",
    )
    objective_scale = _setting("objective", "scale", "s, the constant factor on the index terms.")
    regularization = _setting("objective", "regularization", "rho, the weight of |theta_dot|^2.")
    kink_branch = _setting("objective", "kink_branch", "The subgradient choice at an index's zero.")
    index_scales = _setting(
        "objective",
        "scales",
        "(s_k, s_r) [m^3] the indices are divided by ((1, 1): the paper's problem).",
    )

    def step_bounds(
        self, theta: np.ndarray, previous: np.ndarray | None = None, period: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The box (41, 42) on theta_dot at theta [rad] over ``period`` (default T),
        with a finite ``acceleration_bound`` and the ``previous`` command [rad/s]
        cut to brake and rate-limited (:meth:`StepBox.bounds`; an empty box becomes
        the point of its upper bounds)."""
        lower, upper, _ = self.step_problem.box.bounds(theta, period, previous)
        return lower, upper
