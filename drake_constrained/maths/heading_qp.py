"""The reconfiguring controller's heading step, compiled (``plane`` and ``point``).

:class:`~drake_constrained.laws.reconfigure.HeadingStep` solves, per control step
from theta_0 [rad] over T' [s] (theta~ = theta_0 + T' x),

    minimise    sum_i w_i (x_i - (target_i - theta_0,i) / T')^2      (w_i 1 or 1e-6)
    subject to  lower_box <= x <= upper_box                            [rad/s]
                the tube, linearised at theta_0 and pulled in:  lo <= p_e + T' Jv x + e_p <= hi
                the constraint row:                             f + T' A x + e_f = 0

on daqp, the rows' right-hand sides corrected by what they miss of the exact p_e and
f at each solution (e_p, e_f), until p_e(theta~) is inside the unpulled tube and
|f(theta~)| <= the residual limit. :func:`heading_step` is that loop in one numba
call: the chain's kinematics and the constraint rows (:func:`heading_terms`:
:func:`~drake_constrained.maths.step_terms.world_step_terms` at x = 0 for a unit
period without the indices) and daqp's C call
(:func:`~drake_constrained.maths.daqp_native.quadprog`, the numbers of
``daqp.solve``), with the operations of the law's numpy loop in its order; the
products Jv x, A x are summed in index order where numpy calls BLAS (the same to
round-off). Behind the servo the step's torque rows
(:meth:`~drake_constrained.laws.servo_torque.ServoTorque.rows_for`: exact linear
rows on x, so never corrected) are appended below the constraint row,

                lower_tau <= L_tau x <= upper_tau                       [N m]

(:func:`heading_step`'s ``torque_*`` arguments; none in the ideal loop, where the
operations are those without them).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native
from drake_constrained.maths.chain import chain_kinematics
from drake_constrained.maths.step_qp import second_order_row
from drake_constrained.maths.step_terms import step_box, task_rows


@njit(cache=True)
def heading_terms(theta, R_pre, p_pre, axes, k, p_KC, D_W, p_WC0, values, rows, hessians):
    """[p_WE; f] (3 + m) [m] at theta [rad] into ``values``, their rows [Jv_WE; A]
    (3 + m, n) into ``rows`` and f's second derivatives (m, k, k) into ``hessians``
    unless it is empty: :func:`~drake_constrained.maths.step_terms.task_rows` with a
    unit scale, as :func:`~drake_constrained.maths.step_terms.world_step_terms` at
    x = 0 for a unit period without the indices (the heading step weighs them by 0)."""
    Z, p_E, Jv_E, J_kp, p_C, Jv_C = chain_kinematics(theta, R_pre, p_pre, axes, k, p_KC)
    task_rows(Z, p_E, Jv_E, p_C, Jv_C, k, D_W, p_WC0, 1.0, values, rows, hessians)


@njit(cache=True)
def _clip_into(x, lo, hi, out):
    """np.minimum(np.maximum(x, lo), hi) into out, numpy's choices at ties and NaN."""
    for i in range(x.size):
        v = x[i] if (x[i] >= lo[i] or x[i] != x[i]) else lo[i]
        out[i] = v if (v <= hi[i] or v != v) else hi[i]


@njit(cache=True)
def _row_bounds(lo_p, hi_p, values, e_p, e_f, T, n, upper, lower):
    """The tube's and the constraint's rows' bounds [m/s] into upper, lower after
    the box's n entries: (lo - p_e - e_p) / T, (hi - p_e - e_p) / T, (-f - e_f) / T."""
    for i in range(3):
        lower[n + i] = (lo_p[i] - values[i] - e_p[i]) / T
        upper[n + i] = (hi_p[i] - values[i] - e_p[i]) / T
    for i in range(e_f.size):
        bound = (-values[3 + i] - e_f[i]) / T
        upper[n + 3 + i] = bound
        lower[n + 3 + i] = bound


@njit(cache=True)
def _misses(rows, command, values, exact_values, T, tube_lower, tube_upper, e_p, e_f):
    """What the linear rows miss at the command (exact - linear) into e_p, e_f (the
    first 3 + m rows of ``rows``, the kinematic ones); returns whether p_e there is
    inside the tube and max |f| there [m]."""
    inside = True
    worst = 0.0
    for i in range(values.size):
        product = 0.0
        for j in range(command.size):
            product += rows[i, j] * command[j]
        miss = exact_values[i] - values[i] - T * product
        if i < 3:
            e_p[i] = miss
            inside = inside and tube_lower[i] <= exact_values[i] <= tube_upper[i]
        else:
            e_f[i - 3] = miss
            worst = max(worst, abs(exact_values[i]))
    return inside, worst


@njit(cache=True)
def heading_step(
    theta_0,
    T,
    H,
    weight,
    target,
    tube_lower,
    tube_upper,
    lower_box,
    upper_box,
    setup,
    guess,
    has_guess,
    torque_matrix,
    torque_lower,
    torque_upper,
):
    """The module docstring's step into ``setup``'s ``command`` (n) [rad/s]; returns
    the daqp solves it took, negated when no step holds (a solve failed or no
    correction held: the caller takes its own step; 0: an empty box). ``H`` (n, n)
    = diag(2 w); ``setup``: what stays from step to step, (tube_margin,
    residual_limit [m], corrections, constants, sense, scratch, qp_buffers,
    command), with ``constants`` :func:`heading_terms`' arguments after theta (the
    chain's R_pre, p_pre, axes, k, p_KC, then D_W, p_WC0), ``scratch``
    :func:`heading_scratch`'s arrays for r torque rows, ``qp_buffers`` a
    :class:`~drake_constrained.maths.daqp_native.DaqpBuffers`' ``arguments`` for n
    variables and n + 3 + m + r bounds, ``sense`` (n + 3 + m + r) daqp's senses,
    ``command`` the output buffer. ``guess`` (n) [rad/s] if
    ``has_guess`` (the previous command): the first solve's constraint row is
    second order at it (:func:`~drake_constrained.maths.step_qp.second_order_row`,
    the QP's row), so that it mostly holds without a correction. ``torque_matrix``
    (r, n) [N m s/rad], ``torque_lower``, ``torque_upper`` (r) [N m]: the servo's
    rows on x (r = 0: none)."""
    tube_margin, residual_limit, corrections, constants, sense, scratch, qp_buffers, command = setup
    values, rows, exact_values, exact_rows, F, none, cost, upper, lower = scratch
    n = theta_0.size
    for i in range(n):
        if lower_box[i] > upper_box[i]:
            return 0
    second = F if has_guess else none
    heading_terms(theta_0, *constants, values, rows, second)
    # The torque rows below the kinematic ones (3 + m), their bounds after theirs.
    kinematic = values.size
    for a in range(torque_matrix.shape[0]):
        for j in range(n):
            rows[kinematic + a, j] = torque_matrix[a, j]
    rows_end = n + kinematic  # the bounds' entries up to the constraint row's
    lo_p, hi_p = np.empty(3), np.empty(3)
    share = 0.5 * tube_margin
    for i in range(3):
        slack = share * (tube_upper[i] - tube_lower[i])
        lo_p[i] = tube_lower[i] + slack
        hi_p[i] = tube_upper[i] - slack
    for i in range(n):
        cost[i] = -2.0 * weight[i] * (target[i] - theta_0[i]) / T
    e_p, e_f = np.zeros(3), np.zeros(values.size - 3)
    theta = np.empty(n)
    x = qp_buffers[6]  # the solution (DaqpBuffers.x)
    for solves in range(1, corrections + 1):
        # Every bound written before each solve, as the numpy loop does.
        for i in range(n):
            lower[i] = lower_box[i]
            upper[i] = upper_box[i]
        _row_bounds(lo_p, hi_p, values, e_p, e_f, T, n, upper, lower)
        for a in range(torque_lower.size):
            lower[rows_end + a] = torque_lower[a]
            upper[rows_end + a] = torque_upper[a]
        if solves == 1 and has_guess:
            _clip_into(guess, lower_box, upper_box, theta)
            # second_order_row writes the last m bounds: the constraint row's.
            second_order_row(values[3:], rows, F, theta, T, upper[:rows_end], lower[:rows_end])
        code = daqp_native.quadprog(H, cost, rows, upper, lower, sense, x, False, *qp_buffers)
        if code <= 0:
            return -solves
        _clip_into(x, lower_box, upper_box, command)
        for i in range(n):
            theta[i] = theta_0[i] + T * command[i]
        heading_terms(theta, *constants, exact_values, exact_rows, none)
        inside, worst = _misses(
            rows, command, values, exact_values, T, tube_lower, tube_upper, e_p, e_f
        )
        if inside and worst <= residual_limit:
            return solves
    return -corrections


@njit(cache=True)
def plain_heading_step(
    theta,
    T,
    H,
    weight,
    ridge,
    active,
    p_d_next,
    delta,
    q_lower,
    q_upper,
    speed_limit,
    setup,
    guess,
    has_guess,
    boxes,
):
    """:func:`heading_step` in the ideal loop (theta_0 = theta, the plain box over
    T and the plain tube p_d(t+T) +- delta), its inputs made here: the target
    (``ridge`` [rad] on the ``active`` joints, theta elsewhere), the box
    (:func:`~drake_constrained.maths.step_terms.step_box`'s numbers, into
    ``boxes`` (4, n): lower, upper, the target, spare) and the tube. Returns
    (its return, the distance |theta - ridge| over the active joints [rad])."""
    n = theta.size
    lower_box, upper_box, target = boxes[0], boxes[1], boxes[2]
    squares = 0.0
    for i in range(n):
        if active[i]:
            target[i] = ridge[i]
            squares += (theta[i] - ridge[i]) ** 2
        else:
            target[i] = theta[i]
    step_box(theta, q_lower, q_upper, speed_limit, T, lower_box, upper_box)
    tube_lower, tube_upper = p_d_next - delta, p_d_next + delta
    solves = heading_step(
        theta,
        T,
        H,
        weight,
        target,
        tube_lower,
        tube_upper,
        lower_box,
        upper_box,
        setup,
        guess,
        has_guess,
        np.empty((0, n)),
        np.empty(0),
        np.empty(0),
    )
    return solves, np.sqrt(squares)


def heading_scratch(n: int, m: int, k: int, r: int = 0) -> tuple:
    """The buffers :func:`heading_step` overwrites, for n joints, m rows, a
    constraint point moved by k joints and r torque rows."""
    return (
        np.empty(3 + m),  # [p_WE; f] at theta_0
        np.empty((3 + m + r, n)),  # their rows at theta_0, then the torque rows: the QP's
        np.empty(3 + m),  # [p_WE; f] at the solution
        np.empty((3 + m, n)),  # their rows there (unused)
        np.empty((m, k, k)),  # f's second derivatives at theta_0 (with a guess)
        np.empty((0, 0, 0)),  # none (at the solutions)
        np.empty(n),  # the cost
        np.empty(n + 3 + m + r),  # the bounds
        np.empty(n + 3 + m + r),
    )


AVAILABLE = daqp_native.AVAILABLE
