"""The SQP law: the per-step optimisation (eqs. 33-42) by SNOPT, IPOPT or our SQP.

At each control step t, with period T and decision variable x = theta_dot^s (n),
theta~ = theta(t) + T x:

    minimise   s (-alpha w_k(theta~) - (1 - alpha) w_r(theta~)) + rho |x|^2      (38)
    subject to p_d(t+T) - delta <= p_e(theta~) <= p_d(t+T) + delta  per axis   (39)
               the constraint at theta~                                      (40)
               max(-v, (theta^- - theta)/T) <= x <= min(v, (theta^+ - theta)/T)
                                                                       (41, 42)

- (40) is f(theta~) = 0 for the holonomic kinds (``plane``, ``point``: no drift
  at all) and A(theta~) x_{1..k} = 0 for ``body`` (the paper's letter).
- s = ``objective_scale`` (default 1000): w_k is ~1e-4 m^3, so unscaled the
  objective's gradient in x is ~1e-6 and lies below any solver's optimality
  tolerance; a common factor changes no optimum (``docs/formulation.md``).
- rho = ``regularization`` (default 1e-4, in the scaled objective's units): theta7
  moves neither index nor the constraint nor p_e, and at alpha = 1 the objective
  is flat in most directions, so the per-step problem has a continuum of
  solutions. rho |x|^2 picks the smallest, which makes each step unique (and the
  warm start reproducible). It is ~1e-4 of the scaled w_r term's change over one
  step (s T |grad w_r| |x| ~ 0.5), so it moves no trade-off by a visible amount.
- With ``normalize_indices`` the indices are divided by their own scales first,
  w_k / s_k - w_r / s_r with the scales of
  :func:`~.problem.index_scales` (shared with the QP, so
  both solve the same normalised problem). That is a different problem from the
  paper's; reports label it (:attr:`SqpController.problem_label`).

Implementation. The :class:`MathematicalProgram` is built once in ``__init__``:
one Python cost (the indices), one Drake quadratic cost (rho |x|^2), one Python
constraint holding (39) and (40) as 3 + m rows (one call per iterate evaluates
the kinematics once for both), and one bounding box for (41, 42). Each step only
writes theta(t) into a small holder the callables read, updates the tube's
bounds (p_d(t+T) +- delta) and the box, and warm-starts from the previous step's
solution. The callables branch on dtype: floats give values; AutoDiffXd inputs
give values and analytic gradients (chain rule d/dx = T d/dtheta~, combined
with the input's own derivatives) from :func:`~drake_constrained.maths.indices.
evaluate_indices` and the :class:`~drake_constrained.maths.kinematics.Configuration`
Jacobians. :meth:`Kinematics.at` caches the last q, so cost and constraints at
the same theta~ share one evaluation.

``solver="sqp-daqp"`` (``plane`` and ``point`` kinds) skips the
MathematicalProgram: :func:`~drake_constrained.maths.step_sqp.solve` minimises the
same program (objective, tube, constraint, box, rho, s, kink branch) with compiled
kinematics and indices (:class:`~drake_constrained.maths.step_terms.WorldStepProgram`),
from the same warm start; its BFGS matrix is a discrete state of the Context
(zeroed by the initialisation event). The SQP's loop runs compiled (``compiled=True``:
the evaluations and daqp's C interface from numba, no Python per QP), bit for bit
the Python loop that ``fast_path=False`` keeps as its reference
(tests/test_step_sqp.py); in the ideal loop the whole step is one compiled call
(:class:`~drake_constrained.maths.plain_step.PlainStep`, the same numbers). Per
step it is never worse than SNOPT's objective by 1e-6 relative. A step it does
not converge on is solved again by SNOPT from the same guess
(``StepStatus.RETRIED``, our code; in ``retried_steps``), falling back only if
SNOPT fails too.

Behind the dynamic loop's servo (:meth:`predict_servo`, called by
``build_diagram``): theta~ = theta_0 + T' x with theta_0 and T' from the servo's
predicted lag (:meth:`~.base.ControllerSystem.predicted_step`), the box
rate-limited by ``acceleration_bound`` and cut to brake before the joint limits,
the tube rows also held tau ahead (:func:`~.problem.lookahead_tube`, aimed at
p_d(t + T + tau) from the path's preview when the shell passes ``p_d_ahead``),
the servo's request and gravity's load within the effort limits as linear rows
(:meth:`SqpLaw.limit_torque`, :mod:`~drake_constrained.laws.servo_torque`: SNOPT's
linear constraint, extra rows of our SQP), a step left empty retried without
gravity's rows and then without the rate limit, and one left empty even by the
plain tube falls back to
:func:`~drake_constrained.laws.fallback.tracking_fallback` (docs/optimisers_behind_servo.md).

Failure handling (fallback). When ``result.is_success()`` is false (infeasible,
iteration limit, numerical trouble) the step returns
``StepResult(theta_dot, StepStatus.FALLBACK, solver_code)`` where theta_dot is the
constrained-Jacobian kinematic command with K_k = K_r = 0 and this scenario's K_p
(:func:`~drake_constrained.laws.fallback.fallback_command`, shared
with the QP: tracks p_d, keeps A theta_dot = -k_c f), scaled by one factor into the
speed bound (42) and then clipped to the joint-limit box (41), so it never exceeds
the speed bound nor steps past a joint limit, and leaves the constraint only where
a joint limit cuts it. ``solver_code`` is SNOPT's ``info`` or IPOPT's ``status``
(their own codes), else the ``SolutionResult`` as an int. SNOPT's info 3
("requested accuracy could not be achieved"), which Drake counts as a success, is
accepted and returned as ``StepStatus.INACCURATE`` (counted in the summary's
``inaccurate_steps``).

Warm start. Each solve starts from the previous step's command, the one the
Context holds (:mod:`.base`): the solution, or the fallback command after a
failed step; zeros at the start of a run (Drake's initialisation event). Nothing
of one step is kept on the Python object for the next, so two Contexts of one
diagram, or a Context cloned mid-run, run exactly as each would alone.

The law is :class:`SqpLaw`, built once for one problem (its program, callables and
buffers); :meth:`SqpLaw.step` is a function of the step's inputs, the held command
and the law's state. Its Drake shell is
:class:`~drake_constrained.systems.controllers.sqp.SqpController`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import (
    AutoDiffXd,
    ExtractGradient,
    ExtractValue,
    InitializeAutoDiff,
)
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver

from drake_constrained.errors import ValidationError
from drake_constrained.laws.fallback import fallback_command, tracking_fallback
from drake_constrained.laws.problem import StepResult, StepStatus
from drake_constrained.laws.servo_torque import ServoTorque, TorqueRows
from drake_constrained.laws.step_problem import StepProblem, StepProblemView
from drake_constrained.maths import daqp_native, step_sqp
from drake_constrained.maths.chain import chain_kinematics
from drake_constrained.maths.indices import evaluate_indices, manipulability, w_r
from drake_constrained.maths.plain_step import PlainStep
from drake_constrained.maths.step_sqp import SqpStatus
from drake_constrained.maths.step_terms import WorldStepProgram
from drake_constrained.solvers import (
    FAST_SOLVER,
    SNOPT_INACCURATE,
    STEP_IPOPT_OPTIONS,
    STEP_SNOPT_OPTIONS,
    solver_code,
    solver_options,
)

_CONVERGED = int(SqpStatus.CONVERGED)  # the plain step's solver code, made once


@dataclass
class _StepData:
    """What the cost and constraint callables read: theta(t) [rad], written by
    :meth:`SqpLaw.step` before each Solve."""

    theta: np.ndarray
    #: T' [s] of theta~ = theta + T' x: T, or less behind the predicted servo
    #: (:meth:`~.base.ControllerSystem.predicted_step`, theta then theta_0).
    period: float = 0.0
    #: (theta~ as bytes, value, gradient in x) of the last AutoDiff evaluation.
    objective: tuple | None = None
    #: (theta~ as bytes, rows, gradient in x) of the constraint rows' last AutoDiff
    #: evaluation in this step (they also depend on theta(t): cleared per step).
    rows: tuple | None = None


class SqpLaw(StepProblemView):
    """Eqs. 33-42 solved each step (module docstring) for one
    :class:`~drake_constrained.laws.step_problem.StepProblem`.

    Args:
        step_problem: the box, the tube and the objective.
        solver: ``snopt``, ``ipopt`` or ``sqp-daqp`` (``plane`` and ``point``).
        K_p: the fallback's Cartesian gains [1/s].
        fast_path: with ``sqp-daqp``, run the SQP's loop compiled
            (:func:`~drake_constrained.maths.step_sqp.solve`, ``compiled=True``, where
            :data:`~drake_constrained.maths.daqp_native.AVAILABLE`); ``False``
            keeps the Python loop, the reference it equals bit for bit.

    Attributes:
        state_size: n * n with ``sqp-daqp`` (its BFGS matrix carries from step to
            step), else 0.
    """

    def __init__(
        self, step_problem: StepProblem, *, solver: str, K_p: np.ndarray, fast_path: bool = True
    ):
        self.step_problem = step_problem
        self.problem = problem = step_problem.problem
        self.period = step_problem.period
        self.solver_name = solver
        self.K_p = K_p
        self._behind_servo = False
        #: The servo's torque rows (:meth:`limit_torque`), or ``None``.
        self.servo_torque: ServoTorque | None = None
        self._torque_rows: TorqueRows | None = None  # this step's
        self._torque_binding_stale = False  # the program's rows are not this step's
        self._wide_box = False  # in the step's retry without the rate limit
        arm, constraint = problem.arm, problem.constraint
        n, m = arm.n, constraint.m
        cfg0 = problem.kinematics.at(problem.q0)
        self._set_weights()

        self._step = _StepData(theta=problem.q0.copy(), period=self.period)
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(n, "theta_dot_s")
        prog.AddCost(self._objective, x, description="indices")
        if self.regularization > 0:
            prog.AddQuadraticCost(
                2.0 * self.regularization * np.eye(n), np.zeros(n), x, is_convex=True
            )
        p_e0 = cfg0.p_WE
        self._rows = prog.AddConstraint(
            self._constraint_rows,
            np.concatenate([p_e0 - self.delta, np.zeros(m)]),
            np.concatenate([p_e0 + self.delta, np.zeros(m)]),
            x,
            description="tube_and_constraint",
        )
        self._box = prog.AddBoundingBoxConstraint(-self.speed_limit, self.speed_limit, x)
        self._prog, self._x = prog, x
        self._lower_rows = np.zeros(3 + m)
        self._upper_rows = np.zeros(3 + m)

        if solver == FAST_SOLVER:
            if not step_problem.world_directions:
                raise ValidationError(
                    "solver",
                    solver,
                    "snopt or ipopt for the "
                    f"{constraint.kind.value} constraint kind "
                    f"({FAST_SOLVER} takes plane and point)",
                )
            self._fast = WorldStepProgram(
                problem.chain,
                constraint.D_W,
                constraint.p_WC0,
                self.period,
                self._weight_k,
                self._weight_r,
                self.kink_branch,
            )
            self._workspace = step_sqp.SqpWorkspace(n, 3 + m)
            box = (arm.q_lower, arm.q_upper, self.speed_limit, self.period)
            self._plain = PlainStep(self._fast, box, self.delta, self.regularization)
            # The SQP's BFGS matrix carries from step to step: the law's state
            # (the shell keeps it in the Context).
            self.state_size = n * n
        else:
            self._fast = None
            self.state_size = 0
        #: Whether compute() runs the compiled SQP loop (``fast_path`` above).
        self.compiled_loop = bool(fast_path and self._fast is not None and daqp_native.AVAILABLE)
        self._compiled_box = np.empty(n), np.empty(n)
        self._decide_compiled_box()
        # SNOPT also re-solves the steps sqp-daqp does not converge on.
        if solver in ("snopt", FAST_SOLVER):
            self._solver, table = SnoptSolver(), STEP_SNOPT_OPTIONS
        else:
            self._solver, table = IpoptSolver(), STEP_IPOPT_OPTIONS
        if not self._solver.available() or not self._solver.enabled():
            raise ValidationError("solver", solver, "a solver this Drake build provides")
        self._options = solver_options(self._solver.solver_id(), table)

    def _decide_compiled_box(self) -> None:
        # The compiled loop's plain box applies without a rate limit and a lag:
        # decided when those are set, not per step.
        self._plain_compiled_box = bool(
            self.compiled_loop and not self._behind_servo and not self.step_problem.box.rate_limited
        )
        # One compiled call (maths/plain_step.py) without a look-ahead (or torque rows).
        self._plain_step = self._plain_compiled_box and self.step_problem.tube.lookahead == 0.0

    def _set_weights(self) -> None:
        # Objective weights on w_k and w_r (negative: the program minimises).
        self._weight_k, self._weight_r = self.step_problem.objective.minimised_weights
        # Only the gradients with a nonzero weight (alpha = 0 or 1 skips one).
        self._wanted = tuple(
            name for name, weight in (("w_k", self._weight_k), ("w_r", self._weight_r)) if weight
        )

    def set_alpha(self, alpha: float) -> None:
        """alpha in [0, 1] (checked by the caller), from the next step on."""
        self.step_problem = self.step_problem.with_alpha(alpha)
        self._set_weights()
        self._step.objective = None  # memoised at the old weights
        if self._fast is not None:
            self._fast.set_weights(self._weight_k, self._weight_r)

    def behind_servo(self, lead: float, lookahead: float) -> None:
        """Solve each step where the servo takes the arm: braking delayed by its lead
        G [s], the tube's look-ahead tau [s]; a setting made before a run."""
        self.step_problem = self.step_problem.behind_servo(lead, lookahead)
        self._behind_servo = True
        self._decide_compiled_box()

    def limit_torque(self, torque: ServoTorque) -> None:
        """Bound the servo's predicted request within its effort limits in every
        step's program (:mod:`~drake_constrained.laws.servo_torque`: linear rows on
        x; SNOPT's linear constraint, the SQP's extra rows); behind the servo only
        (after :meth:`behind_servo`), a setting made before a run."""
        if not self._behind_servo:
            raise ValueError("limit_torque needs behind_servo first (the servo's lead)")
        self.servo_torque = torque
        n, r = self.problem.arm.n, torque.size
        self._torque_binding = self._prog.AddLinearConstraint(
            np.zeros((r, n)), np.full(r, -np.inf), np.full(r, np.inf), self._x
        )
        if self._fast is not None:
            self._torque_matrix = np.zeros((r, n))
            self._fast.set_linear_rows(self._torque_matrix)
            self._workspace = step_sqp.SqpWorkspace(n, self._fast.rows)

    def _set_torque_rows(self, theta, theta_0) -> None:
        """This step's torque rows from theta and the servo's v_1 = (theta_0 - theta)
        / G (:meth:`~.base.ControllerSystem.predicted_step` moves theta by G v_1)."""
        lead = self.step_problem.box.lead
        rows = self.servo_torque.rows_for(
            theta, (theta_0 - theta) / lead, theta_0, self._step.period
        )
        self._torque_rows = rows
        if self._fast is not None:
            self._torque_matrix[:] = rows.matrix
        # SNOPT's program gets them when it is solved (_solve_program): on sqp-daqp
        # only a retry's, not one pybind copy every step.
        self._torque_binding_stale = True

    def _relax_gravity(self) -> bool:
        """This step's torque rows without gravity's (:meth:`~drake_constrained.laws.
        servo_torque.TorqueRows.without_gravity`); whether there were any to drop."""
        rows = self._torque_rows
        if rows is None or not rows.has_gravity:
            return False
        self._torque_rows = rows.without_gravity()
        self._torque_binding_stale = True
        return True

    @property
    def program(self) -> MathematicalProgram:
        """The per-step program (built once; its bounds change every step)."""
        return self._prog

    # --- the callables Drake evaluates -------------------------------------------

    def _theta_tilde(self, x) -> tuple[np.ndarray, np.ndarray | None]:
        """theta~ = theta(t) + T x as floats, and dx/d(solver variables) if AutoDiff."""
        if x.dtype == object:
            return self._step.theta + self._step.period * ExtractValue(x).reshape(
                -1
            ), ExtractGradient(x)
        return self._step.theta + self._step.period * x, None

    def _objective(self, x):
        """s (-alpha w_k - (1 - alpha) w_r)(theta~) [scaled m^3]; gradient in x."""
        problem = self.problem
        weight_k, weight_r = self._weight_k, self._weight_r
        if x.dtype != object:
            cfg = problem.kinematics.at(self._step.theta + self._step.period * x)
            k_value = manipulability(cfg.J_kp) if weight_k else 0.0
            r_value = w_r(cfg, problem.constraint) if weight_r else 0.0
            return weight_k * k_value + weight_r * r_value
        # Inlined _theta_tilde: this runs on every solver iterate.
        theta = self._step.theta + self._step.period * ExtractValue(x).reshape(-1)
        # SNOPT evaluates the accepted point again at the end of a solve: keep the
        # last gradient (it depends on theta~ only).
        key = theta.tobytes()
        memo = self._step.objective
        if memo is not None and memo[0] == key:
            return AutoDiffXd(memo[1], memo[2] @ ExtractGradient(x))
        ind = evaluate_indices(
            problem.kinematics.at(theta),
            problem.constraint,
            kink_branch=self.kink_branch,
            which=self._wanted,
        )
        value = weight_k * ind.w_k + weight_r * ind.w_r
        # A zero weight's gradient is zeros (skipped by ``which``): adding it
        # changes no bit, so it is left out.
        if weight_k and weight_r:
            grad_x = self._step.period * (weight_k * ind.grad_w_k + weight_r * ind.grad_w_r)
        elif weight_k:
            grad_x = self._step.period * (weight_k * ind.grad_w_k)
        elif weight_r:
            grad_x = self._step.period * (weight_r * ind.grad_w_r)
        else:
            grad_x = np.zeros(x.size)
        self._step.objective = (key, value, grad_x)
        return AutoDiffXd(value, grad_x @ ExtractGradient(x))

    def _constraint_rows(self, x):
        """[p_e(theta~) (3) [m]; (40) (m)]: f(theta~) [m] or A(theta~) x_1..k [m/s]."""
        if x.dtype == object:
            # Inlined _theta_tilde: this runs on every solver iterate.
            theta = self._step.theta + self._step.period * ExtractValue(x).reshape(-1)
            dx = ExtractGradient(x)
            # SNOPT evaluates the accepted point again at the end of a solve.
            key = theta.tobytes()
            memo = self._step.rows
            if memo is not None and memo[0] == key:
                return InitializeAutoDiff(memo[1], memo[2] @ dx)
        else:
            theta, dx = self._step.theta + self._step.period * x, None
        problem = self.problem
        constraint = problem.constraint
        cfg = problem.kinematics.at(theta)
        k, m = constraint.k, constraint.m
        values = np.empty(3 + m)
        values[:3] = cfg.p_WE
        A = constraint.jacobian(cfg)
        if constraint.holonomic:
            values[3:] = constraint.residual(cfg)
        else:
            x_value = (theta[:k] - self._step.theta[:k]) / self._step.period
            values[3:] = A @ x_value
        if dx is None:
            return values
        T = self._step.period
        gradient = np.zeros((3 + m, x.size))
        gradient[:3] = T * cfg.Jv_WE
        if constraint.holonomic:
            gradient[3:, :k] = T * A  # D^T Jv_WC[:, :k] T
        else:
            # d(A(theta~) x_1..k)/dx = [A | 0] + T sum_b dA[:, b, :] x_b.
            dA = constraint.jacobian_derivative(cfg)  # (m, k, n)
            gradient[3:, :k] = A
            gradient[3:] += T * np.einsum("mbn,b->mn", dA, x_value, optimize=False)
        self._step.rows = (key, values, gradient)
        return InitializeAutoDiff(values, gradient @ dx)

    # --- one step ------------------------------------------------------------------

    def step(
        self, theta, theta_0, T, p_d, p_d_dot, p_d_next, previous=None, state=None, p_d_ahead=None
    ) -> StepResult:
        """One step (module docstring) from theta [rad] with theta~ = theta_0 + T x
        (theta_0 [rad], T [s]: theta and the period, or where the servo takes the
        arm); ``previous`` [rad/s] is the warm start (the held command; ``None``
        starts from zero); ``state`` the ``sqp-daqp`` law's BFGS matrix B (n * n,
        from the Context; ``None``: zeros, not carried), which the result carries
        on. ``p_d_ahead`` [m]: p_d(t + T + tau) from the path's preview, where the
        look-ahead tube aims (``None``: extrapolated from p_d_dot)."""
        plain = self._plain_step and theta_0 is theta and T == self.period == self._fast.period
        if plain and previous is not None and state is not None:
            x = self._plain(theta, previous, p_d_next, state)
            if x is not None:  # else the general path below, the same numbers
                return StepResult(x, StepStatus.OK, _CONVERGED, 1, state)
        self._step.theta = theta_0
        self._step.period = T
        self._step.rows = None
        tube = self.step_problem.tube
        if tube.lookahead > 0.0:
            self._tube_centre = np.array(p_d_next, dtype=float)
            p_e0 = self._end_effector(theta_0)
        else:
            p_e0 = None
        self._lower_rows[:3], self._upper_rows[:3] = tube.position_bounds(
            p_e0, p_d_next, p_d_dot, T, p_d_ahead
        )
        if self._plain_compiled_box:
            # step_bounds as one compiled call into buffers (read only below).
            lower, upper = self._compiled_box
            self.step_problem.box.bounds_into(theta, lower, upper)
        else:
            lower, upper = self.step_bounds(theta_0, previous, T)
        start = np.zeros(theta.size) if previous is None else previous
        if self.servo_torque is not None:
            self._set_torque_rows(theta, theta_0)
        if self._fast is not None:
            self._fast.set_period(T)
            curvature = None if state is None else state.reshape(theta.size, theta.size)
            step = self._compute_fast(theta, theta_0, p_d, p_d_dot, start, lower, upper, curvature)
            return step if state is None else step._replace(state=state)
        result = self._solve_program(np.clip(start, lower, upper), lower, upper)
        if result.status is StepStatus.FALLBACK and self._relax_gravity():
            result = self._solve_program(np.clip(start, lower, upper), lower, upper)
            if result.status is not StepStatus.FALLBACK:
                result = result._replace(status=StepStatus.RETRIED)
        if result.status is StepStatus.FALLBACK and self._torque_rows is not None:
            # Without the rate limit (a constant from theta(0)), the torque rows
            # bounding the change of command where the arm is.
            wide = self.step_problem.box.braking_bounds(theta_0, T)
            retry = self._solve_program(np.clip(start, *wide), *wide)
            if retry.status is not StepStatus.FALLBACK:
                return retry._replace(status=StepStatus.RETRIED)
        if result.status is StepStatus.FALLBACK and self.lookahead > 0.0:
            result = self._without_lookahead(
                np.clip(start, lower, upper), lower, upper, p_d_next, result.solver_code
            )
        if result.status is StepStatus.FALLBACK and self.lookahead > 0.0:
            command = self._tracking_fallback(theta_0, T, p_d_next, start, lower, upper)
            if command is not None:
                return result._replace(theta_dot=command)
        if result.status is StepStatus.FALLBACK:
            command = fallback_command(
                self.problem, self.K_p, theta, p_d, p_d_dot, self.speed_limit, lower, upper
            )
            return result._replace(theta_dot=command)
        return result

    def _end_effector(self, theta) -> np.ndarray:
        """p_e(theta) [m] in W: the compiled chain's on ``sqp-daqp`` (its step's own
        kinematics; Drake's to round-off, one call, not five), Drake's for SNOPT/IPOPT."""
        if self._fast is None:
            return self.problem.kinematics.at(theta).p_WE
        return chain_kinematics(theta, *self.problem.chain)[1]

    def _solve_program(self, guess, lower, upper) -> StepResult:
        """The step's MathematicalProgram by SNOPT or IPOPT from ``guess``: OK,
        INACCURATE (SNOPT's info 3) or FALLBACK (``theta_dot`` then unusable)."""
        self._rows.evaluator().set_bounds(self._lower_rows, self._upper_rows)
        self._box.evaluator().set_bounds(lower, upper)
        if self._torque_binding_stale:
            rows = self._torque_rows
            self._torque_binding.evaluator().UpdateCoefficients(rows.matrix, rows.lower, rows.upper)
            self._torque_binding_stale = False
        result = self._solver.Solve(self._prog, guess, self._options)
        code = solver_code(result)
        # x is the program's only variable vector, in order: get_x_val() is
        # GetSolution(self._x) without the per-variable look-up.
        x = result.get_x_val()
        if result.is_success() and np.all(np.isfinite(x)):
            inaccurate = self._solver.solver_id() == SnoptSolver.id() and code == SNOPT_INACCURATE
            return StepResult(x, StepStatus.INACCURATE if inaccurate else StepStatus.OK, code)
        return StepResult(x, StepStatus.FALLBACK, code)

    def _without_lookahead(self, guess, lower, upper, p_d_next, code) -> StepResult:
        """The step again by SNOPT with the plain tube p_d(t+T) +- delta (no
        look-ahead rows' bounds; ``p_d_next`` [m], ``None``: read back from the
        tube's centre): where the look-ahead leaves no room, the tube itself may
        (RETRIED, with the first solver's ``code``; FALLBACK if not)."""
        if p_d_next is None:
            p_d_next = self._tube_centre
        self._lower_rows[:3], self._upper_rows[:3] = self.step_problem.tube.plain(p_d_next)
        step = self._solve_program(guess, lower, upper)
        if step.status is StepStatus.FALLBACK:
            return step
        return StepResult(step.theta_dot, StepStatus.RETRIED, int(code))

    def _compute_fast(
        self, theta, theta_0, p_d, p_d_dot, start, lower, upper, curvature
    ) -> StepResult:
        """The step by :func:`~drake_constrained.maths.step_sqp.solve` from
        ``start`` (which it clips to the box, as the guess SNOPT gets is); its code
        is the :class:`~drake_constrained.maths.step_sqp.SqpStatus`. The BFGS matrix
        ``curvature`` (a view of the Context's copy, updated in place; ``None``
        outside a simulation: zeros) is the law's state."""
        self._fast.theta = theta_0
        row_lower, row_upper = self._lower_rows, self._upper_rows
        if self._torque_rows is not None:
            row_lower = np.concatenate([row_lower, self._torque_rows.lower])
            row_upper = np.concatenate([row_upper, self._torque_rows.upper])
        result = step_sqp.solve(
            self._fast,
            start,
            lower,
            upper,
            row_lower,
            row_upper,
            self.regularization,
            curvature=curvature,
            workspace=self._workspace,
            compiled=self.compiled_loop,
        )
        if curvature is not None:
            curvature[:] = result.curvature
        if result.status is SqpStatus.CONVERGED and np.isfinite(result.x).all():
            return StepResult(result.x, StepStatus.OK, int(result.status))
        if self._relax_gravity():
            step = self._compute_fast(theta, theta_0, p_d, p_d_dot, start, lower, upper, curvature)
            if step.status is StepStatus.OK:
                return step._replace(status=StepStatus.RETRIED)
            return step
        if self._torque_rows is not None and not self._wide_box:
            # Without the rate limit (a constant from theta(0)), the torque rows
            # bounding the change of command where the arm is; once.
            self._wide_box = True
            wide = self.step_problem.box.braking_bounds(theta_0, self._step.period)
            step = self._compute_fast(theta, theta_0, p_d, p_d_dot, start, *wide, curvature)
            self._wide_box = False
            if step.status is not StepStatus.FALLBACK:
                return step._replace(status=StepStatus.RETRIED)
        # A step our SQP does not converge on (none of the full reproduction's
        # ~900,000 since the BFGS restart on d'Hd < 0) is solved by SNOPT from the
        # same guess, like the QP's OSQP -> Clarabel retry; the code stays ours,
        # saying why.
        guess = np.clip(start, lower, upper)
        retry = self._solve_program(guess, lower, upper)
        if retry.status is StepStatus.FALLBACK and self.lookahead > 0.0:
            retry = self._without_lookahead(
                guess, lower, upper, p_d_next=None, code=int(result.status)
            )
        if retry.status is not StepStatus.FALLBACK:
            return StepResult(retry.theta_dot, StepStatus.RETRIED, int(result.status))
        if self._wide_box:
            # The retry without the rate limit failed too: the caller falls back
            # within the rate-limited box.
            return StepResult(start, StepStatus.FALLBACK, int(result.status))
        if self.lookahead > 0.0:
            command = self._tracking_fallback(
                theta_0, self._step.period, self._tube_centre, start, lower, upper
            )
            if command is not None:
                return StepResult(command, StepStatus.FALLBACK, int(result.status))
        command = fallback_command(
            self.problem, self.K_p, theta, p_d, p_d_dot, self.speed_limit, lower, upper
        )
        return StepResult(command, StepStatus.FALLBACK, int(result.status))

    def _tracking_fallback(self, theta_0, T, p_d_next, start, lower, upper):
        """:func:`~drake_constrained.laws.fallback.tracking_fallback` with this step's
        torque rows, else (they and the box do not meet, or none) without them."""
        if self._torque_rows is not None:
            command = tracking_fallback(
                self.problem, theta_0, T, p_d_next, start, lower, upper, self._torque_rows
            )
            if command is not None:
                return command
        return tracking_fallback(self.problem, theta_0, T, p_d_next, start, lower, upper)
