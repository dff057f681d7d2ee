"""The QP law: the per-step problem (eqs. 38-42) linearised at theta(t), one QP a step.

Decision variable x = theta_dot (n) [rad/s], held over the step [t, t + T]. With
g = alpha grad w_k + (1 - alpha) grad w_r [m^3/rad] at theta(t), the QP is

    minimise    -s T g . x + rho |x|^2                                    (38')
    subject to  p_d(t+T) - p_e - delta <= T Jv_WE x <= p_d(t+T) - p_e + delta (39')
                f + T A x[:k] + (T^2/2) x' F x = 0   (holonomic kinds)    (40')
                q_lower <= theta + T x <= q_upper                          (41)
                |x_i| <= min(velocity_bound, v_max_i)                      (42)

s = ``objective_scale`` (a common factor: no optimum moves, but the solver sees
the ~1e-4 m^3 differences of w_k), rho = ``regularization`` [in the scaled
objective's units per (rad/s)^2]. T g . x is the first-order change of the
weighted index over the step, so (38') is eq. 38 linearised; (39') is eq. 39 with
p_e(theta + T x) ~ p_e + T Jv_WE x. See ``docs/qp_and_diffik.md``.

The constraint (40'). For the holonomic kinds (``plane``, ``point``, ``rcm``) it is
the SQP's position-level f(theta~) = 0 to second order: f, A = df/dtheta and
F_i = d^2 f_i / dtheta^2 (k x k, :meth:`Constraint.jacobian_derivative`) at
theta(t). The quadratic term is held at a guess x^ (first the previous command):

    A x = -f / T - (T/2) x^' F x^

(the row divided by T, in m/s like the tube rows). After a solve the row is
rebuilt at x^ = x and solved again (warm-started) while the second-order model's
residual |f + T A x + (T^2/2) x' F x| exceeds :data:`SECOND_ORDER_TOLERANCE`, at
most :data:`MAX_RELINEARISATIONS` times (usually once). Only the right-hand side
moves, so the LP-like solution moves continuously with it; Newton's form, with
A + T x^' F as the row, turns the row and makes the solution jump between
vertices (docs/qp_and_diffik.md). What is
left is the model's third-order error, ~ T^3 |x|^3 |f'''| / 6 ~ 1e-8 m per step,
and it is not carried over: the next step starts from the actual f. For ``body``
(no residual) the row is A x = 0 at theta(t). ``constraint_level="velocity"``
keeps the earlier law A x = -k_c f, k_c = ``constraint.gain`` [1/s] (the
position form is its k_c = 1/T with the second-order term).

Regularisation. rho = 1e-4 by default. The linear objective alone is flat in
every direction g misses (theta7 moves nothing; at alpha = 1 only theta3 moves
w_k), so the QP would have a face of optima and ADMM would wander on it;
rho |x|^2 picks the least-speed point of that face. It is small on purpose: the
unconstrained optimum x = s T g / (2 rho) is 5e4 g [rad/s], beyond the 0.5 rad/s
box for any |g| > 1e-5 m^3/rad, so wherever the paper's objective has a
preference, the regulariser does not change it.

Tracking. The default (``tracking="tube"``) is the paper's eq. 39: p_e may move
anywhere in the +-delta box around p_d(t+T), and that freedom is what the
objective trades for manipulability; the same tube makes the QP the SQP's
first-order model, so the two are comparable. ``tracking="feedback"`` replaces
the tube by the equality Jv_WE x = u_p = K_p (p_d - p_e) + p_d_dot (the kinematic
controller's task, no tube): the indices are then optimised only in the n - 3 - m
dimensional null space, and delta is unused.

Solvers. daqp (default), a dense active-set method, one direct ``daqp.solve``
per solve (H = 2 rho I, so rho > 0; the box as its simple bounds). For ``plane``
and ``point`` every term comes from one compiled call at theta(t)
(:class:`~drake_constrained.maths.step_qp.WorldQpTerms`: the chain's kinematics,
the weighted index gradient, f, A, F) and the program lives in buffers made at
construction and overwritten every step, so no MathematicalProgram is touched
(0.9-1.1x a bare DoDifferentialInverseKinematics call; ``fast_path=False`` keeps
the path below, its reference). With the tube and the position-level row (the
defaults) the whole step is one compiled call
(:func:`~drake_constrained.maths.step_qp.tube_step`, daqp's C interface from
numba: no Python per solve), bit for bit the Python loop ``compiled=False``
keeps. For ``body`` and ``rcm`` the program's bindings
are read back into the same daqp call. OSQP or Clarabel solve the
MathematicalProgram: one instance and one ``SolverOptions`` made at construction
(see :func:`solver_options`); the program is built once and only its
coefficients and bounds change per step. Drake's OsqpSolver warm-starts x from
the initial guess, so the previous command (the Context's held state, zeros at
the start of a run: :mod:`.base`) is passed as the guess; Clarabel is an
interior-point method and has no warm start.

Retry. When OSQP stops without converging (its iteration limit, or "solved
inaccurate", which Drake would report as success), Clarabel solves the same
program; such a step is ``StepStatus.RETRIED`` with OSQP's code (it happens on
nearly linear programs: some arms and constraint offsets, where ADMM crawls),
counted in the summary's ``retried_steps``, not as a failure.

Behind the dynamic loop's servo (:meth:`QpLaw.behind_servo`): linearised
at theta_0 with the period T' of the servo's predicted lag
(:meth:`~.base.ControllerSystem.predicted_step`), the box rate-limited and cut to
brake before the joint limits, the tube rows also held tau ahead (aimed at p_d(t +
T + tau) from the path's preview when the shell passes ``p_d_ahead``); on the
compiled path also the servo's request and gravity's load within the effort
limits as daqp rows (:meth:`QpLaw.limit_torque`,
:mod:`~drake_constrained.laws.servo_torque`), a step left empty retried without
gravity's rows and then without the rate limit, then
:func:`~drake_constrained.laws.fallback.tracking_fallback`
(docs/optimisers_behind_servo.md).

Failure. A step whose solve fails (infeasible, or no convergence after the
retry) returns
``StepStatus.FALLBACK`` with the solver's code, and the command of the kinematic
controller with K_k = K_r = 0 (the same constrained-Jacobian law, shared with the
SQP: :func:`~drake_constrained.laws.fallback.fallback_command`):
scaled uniformly into the velocity box (which keeps A x = -k_c f up to that factor)
and then clipped to the joint-limit box.
Solver codes: daqp's exit flag (1 optimal, -1 infeasible, -2 cycling, -4
iteration limit, ...); OSQP's ``status_val`` (1 solved, 2 solved inaccurate, 3 primal
infeasible, 5 dual infeasible, 7 iteration limit, ...); Clarabel's Drake
``SolutionResult`` value (-2 infeasible, -6 iteration limit, ...); -100 when the
joint-limit box is empty (theta outside its limits), in which case nothing is
solved.

The law is :class:`QpLaw`: built once for one problem (its program, solvers and
buffers, which every step overwrites), its :meth:`QpLaw.step` a function of the
step's inputs and the held command (nothing of a step is kept for the next). Its
Drake shell is :class:`~drake_constrained.systems.controllers.qp.QpController`.
"""

from __future__ import annotations

import daqp
import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, OsqpSolver, SolutionResult

from drake_constrained.errors import ValidationError
from drake_constrained.laws.fallback import fallback_command
from drake_constrained.laws.problem import StepResult, StepStatus, task_velocity
from drake_constrained.laws.qp_behind_servo import QpBehindServo
from drake_constrained.laws.servo_torque import ServoTorque, TorqueRows
from drake_constrained.laws.settings import ConstraintLevel, Tracking
from drake_constrained.laws.step_problem import StepProblem, StepProblemView
from drake_constrained.maths import daqp_native
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.step_qp import (
    TubeStep,
    WorldQpTerms,
    qp_bounds,
    second_order_row,
)
from drake_constrained.solvers import DAQP_PRIMAL_TOLERANCE, qp_solver_options

#: OSQP's status_val for "solved" (OSQP 1.x, the one in Drake 1.51).
OSQP_SOLVED = 1
#: OSQP's "solved inaccurate" and "iteration limit": no verdict, so worth a retry.
OSQP_NOT_CONVERGED = (2, 7)

#: daqp's exit flag for an infeasible program.
DAQP_INFEASIBLE = -1

#: Solver code for a step whose joint-limit box is empty (no solve attempted).
EMPTY_BOX_CODE = -100

#: Residual [m] of the second-order constraint model above which the row is
#: linearised again at the new solution (the tolerance is 1e-3 of the 1e-6 m the
#: constraint is held to), and how many times at most.
SECOND_ORDER_TOLERANCE = 1e-8
MAX_RELINEARISATIONS = 3


def _clip(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """np.clip(x, lo, hi), the same numbers: np.clip's dispatch costs ~2.5 us at
    n = 7, its two halves ~1 us, and the fast path clips ~3 times per step."""
    return np.minimum(np.maximum(x, lo), hi)


class QpLaw(StepProblemView, QpBehindServo):
    """The QP law for one :class:`~drake_constrained.laws.step_problem.StepProblem`
    (module docstring).

    Args:
        step_problem: eqs. 33-42 (box, tube, objective) for this controller.
        K_p: Cartesian gains [1/s] of ``tracking="feedback"`` and the fallback.
        qp_solver: ``daqp``, ``osqp`` or ``clarabel``.
        tracking, constraint_level: :class:`~drake_constrained.laws.settings.
            Tracking`, :class:`~drake_constrained.laws.settings.ConstraintLevel`.
        fast_path, compiled: the compiled paths where they apply (module
            docstring, "Solvers"; :class:`~drake_constrained.systems.controllers.
            qp.QpController`).
    """

    def __init__(
        self,
        step_problem: StepProblem,
        *,
        K_p: np.ndarray,
        qp_solver: str,
        tracking: Tracking,
        constraint_level: ConstraintLevel,
        fast_path: bool = True,
        compiled: bool = True,
    ):
        self.step_problem = step_problem
        self.problem = problem = step_problem.problem
        self.period = period = step_problem.period
        self.K_p = K_p
        self.qp_solver = qp_solver
        self.tracking = tracking
        self.constraint_level = constraint_level
        kink_branch = step_problem.objective.kink_branch
        arm = problem.arm
        n, k, m = arm.n, arm.k, problem.constraint.m
        self._behind_servo = False
        #: The servo's torque rows (:meth:`limit_torque`), or ``None``.
        self.servo_torque: ServoTorque | None = None
        self._torque_rows: TorqueRows | None = None  # this step's
        # The program, built once; per step only coefficients and bounds change.
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(n, "theta_dot")
        # OSQP needs a quadratic cost even when rho = 0 (then Q = 0, an LP).
        prog.AddQuadraticCost(2.0 * self.regularization * np.eye(n), np.zeros(n), x, is_convex=True)
        self._cost = prog.AddLinearCost(np.zeros(n), 0.0, x).evaluator()
        if self.tracking is Tracking.TUBE:
            self._tracking = prog.AddLinearConstraint(
                np.zeros((3, n)), -np.ones(3), np.ones(3), x
            ).evaluator()
        else:
            self._tracking = prog.AddLinearEqualityConstraint(
                np.zeros((3, n)), np.zeros(3), x
            ).evaluator()
        self._constraint = prog.AddLinearEqualityConstraint(
            np.zeros((m, k)), np.zeros(m), x[:k]
        ).evaluator()
        self._box = prog.AddBoundingBoxConstraint(
            -self.speed_limit, self.speed_limit, x
        ).evaluator()
        self._prog = prog
        self._x = x
        if qp_solver == "daqp":
            if self.regularization <= 0:
                raise ValidationError(
                    "regularization",
                    self.regularization,
                    "a weight > 0 with qp_solver daqp (it needs a positive definite Hessian)",
                )
            self._dense_hessian = 2.0 * self.regularization * np.eye(n)
            equality = 5  # daqp's sense flag for an equality row
            tracking_sense = 0 if self.tracking is Tracking.TUBE else equality
            self._dense_sense = np.array(
                [0] * n + [tracking_sense] * 3 + [equality] * m, dtype=np.int32
            )
        # plane and point on daqp: the compiled terms and the dense program in
        # buffers, overwritten every step (module docstring, "Solvers").
        self._terms = None
        if fast_path and qp_solver == "daqp" and step_problem.world_directions:
            self._terms = WorldQpTerms(
                problem.chain,
                problem.constraint.D_W,
                problem.constraint.p_WC0,
                *self.step_problem.objective.index_weights,
                kink_branch,
            )
            self._cost_scale = -self.objective_scale * period
            self._dense_cost = np.empty(n)
            self._dense_upper = np.empty(n + 3 + m)
            self._dense_lower = np.empty(n + 3 + m)
        #: Whether compute() runs the step compiled (``compiled`` above).
        self.compiled_step = bool(
            compiled
            and self._terms is not None
            and daqp_native.AVAILABLE
            and self.tracking is Tracking.TUBE
            and self.constraint_level is ConstraintLevel.POSITION
        )
        if self.compiled_step:
            # tube_step on packed buffers, one call (maths/step_qp.py's TubeStep).
            self._tube = TubeStep(
                self._terms,
                (arm.q_lower, arm.q_upper, self.speed_limit, self.period),
                self.delta,
                self._cost_scale,
                self._dense_hessian,
                self._dense_sense,
                DAQP_PRIMAL_TOLERANCE,
                SECOND_ORDER_TOLERANCE,
                MAX_RELINEARISATIONS,
            )
        self._solver = OsqpSolver() if qp_solver == "osqp" else ClarabelSolver()
        self._options = qp_solver_options(qp_solver)
        # ADMM crawls on the nearly linear programs that some arms and constraint
        # offsets give (the objective is linear, the regulariser tiny): when OSQP
        # runs out of iterations, the interior point solves the same program.
        self._retry_solver = ClarabelSolver() if qp_solver == "osqp" else None
        self._retry_options = qp_solver_options("clarabel")
        self._decide_compiled_step()

    def _decide_compiled_step(self) -> None:
        # The compiled step knows the plain box only (no rate limit, no lag):
        # decided when those are set, not per step.
        self._plain_compiled_step = bool(
            self.compiled_step and not self._behind_servo and not self.step_problem.box.rate_limited
        )

    def set_alpha(self, alpha: float) -> None:
        """alpha in [0, 1] (checked by the caller), from the next step on."""
        self.step_problem = self.step_problem.with_alpha(alpha)
        if self._terms is not None:
            self._terms.set_weights(*self.step_problem.objective.index_weights)

    def behind_servo(self, lead: float, lookahead: float) -> None:
        """Solve each step where the servo takes the arm: braking delayed by its lead
        G [s], the tube's look-ahead tau [s] (0: none); a setting made before a run."""
        self.step_problem = self.step_problem.behind_servo(lead, lookahead)
        self._behind_servo = True
        self._decide_compiled_step()

    @property
    def fast_path(self) -> bool:
        """Whether :meth:`compute` takes the compiled path (``plane`` and ``point``
        on daqp; module docstring, "Solvers") rather than the MathematicalProgram's."""
        return self._terms is not None

    def step(
        self, theta, theta_0, T, p_d, p_d_dot, p_d_next, previous=None, p_d_ahead=None
    ) -> StepResult:
        """One step (module docstring) from theta [rad], linearised at theta_0 [rad]
        with theta~ = theta_0 + T x (T [s]: the period, or less behind the servo,
        :meth:`~drake_constrained.systems.controllers.base.ControllerSystem.
        predicted_step`); ``previous`` [rad/s] is the held command (OSQP's warm
        start; ``None``: a cold start); ``p_d_ahead`` [m]: p_d(t + T + tau) from the
        path's preview, where the look-ahead tube aims (``None``: extrapolated)."""
        if self._plain_compiled_step:
            return self._compute_compiled(theta, p_d, p_d_dot, p_d_next, previous)
        if self._terms is not None:
            return self._compute_world(
                theta, theta_0, T, p_d, p_d_dot, p_d_next, previous, p_d_ahead
            )
        problem = self.problem
        constraint = problem.constraint
        # Linearised where the step starts, or where the servo takes the arm with
        # the previous command: theta~ = theta_0 + T x.
        cfg = problem.kinematics.at(theta_0)
        k = problem.arm.k
        box = self.step_problem.box
        lo, hi, empty = box.bounds(cfg.q, T)
        if empty:
            return self._fall_back(theta, p_d, p_d_dot, lo, hi, EMPTY_BOX_CODE)
        lo, hi = box.limit(theta_0, lo, hi, previous)

        # The dense path is the fast one; OSQP's and Clarabel's keep their numbers.
        ind = evaluate_indices(
            cfg, constraint, kink_branch=self.kink_branch, compiled=self.qp_solver == "daqp"
        )
        weight_k, weight_r = self.step_problem.objective.index_weights
        g = weight_k * ind.grad_w_k + weight_r * ind.grad_w_r
        self._cost.UpdateCoefficients(-self.objective_scale * T * g)
        if self.tracking is Tracking.TUBE:
            # (39') divided by T: rows in m/s, the tube is delta / T wide.
            self._tracking.UpdateCoefficients(
                cfg.Jv_WE,
                *self.step_problem.tube.velocity_rows(cfg.p_WE, p_d_next, p_d_dot, T, p_d_ahead),
            )
        else:
            self._tracking.UpdateCoefficients(
                cfg.Jv_WE, task_velocity(self.K_p, p_d, cfg.p_WE, p_d_dot)
            )
        self._box.set_bounds(lo, hi)
        A = constraint.jacobian(cfg)
        f = constraint.residual(cfg)
        guess = previous
        if not constraint.holonomic or self.constraint_level is ConstraintLevel.VELOCITY:
            self._constraint.UpdateCoefficients(A, -constraint.gain * f)
            return self._solve(theta, p_d, p_d_dot, lo, hi, guess)
        dA = constraint.jacobian_derivative(cfg)[:, :, :k]  # (m, k, k): F_i[j, l]
        F = 0.5 * (dA + dA.transpose(0, 2, 1))  # symmetric, as a Hessian is

        def solve_at(x_hat):
            xk = x_hat[:k]
            self._constraint.UpdateCoefficients(A, -f / T - 0.5 * T * ((F @ xk) @ xk))
            step = self._solve(theta, p_d, p_d_dot, lo, hi, x_hat)
            xk = step.theta_dot[:k]
            model = f + T * (A @ xk) + 0.5 * T * T * ((F @ xk) @ xk)  # [m]
            return step, np.max(np.abs(model))

        return self._second_order_solves(self._first_guess(guess, lo, hi), solve_at)

    def _compute_world(
        self, theta, theta_0, T, p_d, p_d_dot, p_d_next, previous, p_d_ahead=None
    ) -> StepResult:
        """:meth:`step` for ``plane`` and ``point`` on daqp: the terms from one
        compiled call (:mod:`~drake_constrained.maths.step_qp`), the program in
        buffers made at construction, one direct daqp call per solve."""
        terms, arm = self._terms, self.problem.arm
        n = arm.n
        upper, lower = self._dense_upper, self._dense_lower
        terms.evaluate(theta_0)
        if self.servo_torque is not None:
            # v_1 = (theta_0 - theta) / G: predicted_step moves theta by G v_1.
            v1 = (theta_0 - theta) / self.step_problem.box.lead
            self._torque_rows = self.servo_torque.rows_for(theta, v1, theta_0, T)
        if self.tracking is Tracking.TUBE:
            centre, half_width = (p_d_next - terms.p_WE) / T, self.delta / T
        else:
            centre = task_velocity(self.K_p, p_d, terms.p_WE, p_d_dot)
            half_width = 0.0
        if qp_bounds(
            theta_0, arm.q_lower, arm.q_upper, self.speed_limit, T, centre, half_width, upper, lower
        ):
            return self._fall_back(theta, p_d, p_d_dot, lower[:n], upper[:n], EMPTY_BOX_CODE)
        box = self.step_problem.box
        if previous is not None and box.rate_limited:
            lower[:n], upper[:n] = box.limit(theta_0, lower[:n], upper[:n], previous)
        if self.lookahead > 0.0:
            lower[n : n + 3], upper[n : n + 3] = self.step_problem.tube.velocity_rows(
                terms.p_WE, p_d_next, p_d_dot, T, p_d_ahead
            )
        cost_scale = self._cost_scale if T == self.period else -self.objective_scale * T
        cost = np.multiply(cost_scale, terms.gradient, out=self._dense_cost)
        if self.constraint_level is ConstraintLevel.VELOCITY:
            upper[n + 3 :] = lower[n + 3 :] = -self.problem.constraint.gain * terms.f
            return self._solve_direct(theta, p_d, p_d_dot, cost, terms.rows, upper, lower)

        def solve_at(x_hat):
            second_order_row(terms.f, terms.rows, terms.F, x_hat, T, upper, lower)
            step = self._solve_direct(theta, p_d, p_d_dot, cost, terms.rows, upper, lower)
            if step.status is StepStatus.FALLBACK:
                return step, 0.0
            return step, second_order_row(
                terms.f, terms.rows, terms.F, step.theta_dot, T, upper, lower
            )

        def solve_in(box_lower, box_upper):
            lower[:n], upper[:n] = box_lower, box_upper
            return self._second_order_solves(
                self._first_guess(previous, lower[:n], upper[:n]), solve_at
            )

        step = solve_in(lower[:n], upper[:n])
        if step.status is StepStatus.FALLBACK and self.lookahead > 0.0:
            step = self._behind_servo_retries(
                step, solve_in, theta_0, T, p_d_next, previous, (theta, p_d, p_d_dot)
            )
        return step

    def _compute_compiled(self, theta, p_d, p_d_dot, p_d_next, previous) -> StepResult:
        """:meth:`_compute_world` with the tube and the position-level row as one
        compiled call (:func:`~drake_constrained.maths.step_qp.tube_step`, on the
        packed buffers of :class:`~drake_constrained.maths.step_qp.TubeStep`)."""
        tube = self._tube
        code, solves, empty = tube(theta, p_d_next, previous)
        if empty:
            return self._fall_back(
                theta, p_d, p_d_dot, tube.box_lower, tube.box_upper, EMPTY_BOX_CODE
            )
        if code <= 0:
            return self._fall_back(
                theta, p_d, p_d_dot, tube.box_lower, tube.box_upper, int(code)
            )._replace(solves=solves)
        return StepResult(tube.command.copy(), StepStatus.OK, int(code), solves)

    def _first_guess(self, previous, lo, hi) -> np.ndarray:
        """x^ of the first solve [rad/s]: the held command inside the box, or zeros."""
        return np.zeros(lo.size) if previous is None else _clip(previous, lo, hi)

    def _second_order_solves(self, x_hat, solve_at) -> StepResult:
        """The position-level row's solves (module docstring): ``solve_at(x^)``
        holds the row's second-order term at the guess x^, solves, and returns the
        step and the model's residual max |f + T A x + (T^2/2) x' F x| [m] at its
        command x, which is the next guess while the residual is above
        :data:`SECOND_ORDER_TOLERANCE` (at most :data:`MAX_RELINEARISATIONS` more
        solves). A itself never changes, so the LP-like solution moves continuously
        with the guess. The step's ``solves`` counts them."""
        solves, retried = 0, False
        while True:
            step, residual = solve_at(x_hat)
            solves += 1
            retried = retried or step.status is StepStatus.RETRIED
            if (
                step.status is StepStatus.FALLBACK
                or residual <= SECOND_ORDER_TOLERANCE
                or solves > MAX_RELINEARISATIONS
            ):
                if retried and step.status is StepStatus.OK:
                    step = step._replace(status=StepStatus.RETRIED)
                return step._replace(solves=solves)
            x_hat = step.theta_dot

    def _solve(self, theta, p_d, p_d_dot, lo, hi, guess) -> StepResult:
        """One solve of the program as it stands, with the retry and the fallback."""
        if self.qp_solver == "daqp":
            return self._solve_dense(theta, p_d, p_d_dot, lo, hi)
        result = self._solver.Solve(self._prog, guess, self._options)
        if self.qp_solver == "osqp":
            code = int(result.get_solver_details().status_val)
            ok = result.is_success() and code == OSQP_SOLVED
        else:
            code = int(result.get_solution_result())
            ok = result.get_solution_result() == SolutionResult.kSolutionFound
        status = StepStatus.OK
        if not ok and self._retry_solver is not None and code in OSQP_NOT_CONVERGED:
            result = self._retry_solver.Solve(self._prog, None, self._retry_options)
            ok = result.get_solution_result() == SolutionResult.kSolutionFound
            status = StepStatus.RETRIED  # the code stays OSQP's, saying why
        if not ok:
            return self._fall_back(theta, p_d, p_d_dot, lo, hi, code)
        # x is the only decision variable: get_x_val() is GetSolution(x), cheaper.
        return StepResult(result.get_x_val(), status, code)

    def _solve_dense(self, theta, p_d, p_d_dot, lo, hi) -> StepResult:
        """The program as it stands by one direct daqp call (no MathematicalProgram
        solve): H = 2 rho I, the box as daqp's simple bounds, then the 3 tracking
        and m constraint rows, read back from the program's bindings. Its code is
        daqp's exit flag (1 optimal; <= 0 infeasible or failed, then the fallback)."""
        J = self._tracking.GetDenseA()
        A = self._constraint.GetDenseA()
        n, k = J.shape[1], A.shape[1]
        rows = np.zeros((3 + A.shape[0], n))
        rows[:3] = J
        rows[3:, :k] = A
        b = self._constraint.lower_bound()
        upper = np.concatenate([hi, self._tracking.upper_bound(), b])
        lower = np.concatenate([lo, self._tracking.lower_bound(), b])
        return self._solve_direct(theta, p_d, p_d_dot, self._cost.a(), rows, upper, lower)

    def _solve_direct(self, theta, p_d, p_d_dot, cost, rows, upper, lower) -> StepResult:
        """min 1/2 x' H x + cost . x over lower <= [x; rows x] <= upper by daqp, H =
        2 rho I: the first n bounds are the box (daqp's simple bounds), then the 3
        tracking rows and the m constraint rows of ``rows`` (3 + m, n)."""
        n = rows.shape[1]
        lo, hi = lower[:n], upper[:n]
        sense = self._dense_sense
        torque = self._torque_rows
        if torque is not None:
            # Behind the servo: its predicted request within the limits, as rows
            # after the tracking and constraint rows.
            rows = np.vstack([rows, torque.matrix])
            upper = np.concatenate([upper, torque.upper])
            lower = np.concatenate([lower, torque.lower])
            sense = self._torque_sense
        x, _, code, _ = daqp.solve(
            self._dense_hessian,
            cost,
            rows,
            upper,
            lower,
            sense,
            primal_tol=DAQP_PRIMAL_TOLERANCE,
        )
        if code <= 0:
            return self._fall_back(theta, p_d, p_d_dot, lo, hi, int(code))
        # daqp holds bounds to its primal tolerance; the box is exact by a clip.
        return StepResult(_clip(x, lo, hi), StepStatus.OK, int(code))

    def _fall_back(self, theta, p_d, p_d_dot, lo, hi, code: int) -> StepResult:
        """The kinematic command (K_k = K_r = 0) brought inside the bounds (after
        one solve, or none on an empty box)."""
        command = fallback_command(
            self.problem, self.K_p, theta, p_d, p_d_dot, self.speed_limit, lo, hi
        )
        return StepResult(command, StepStatus.FALLBACK, code, 0 if code == EMPTY_BOX_CODE else 1)
