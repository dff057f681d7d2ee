"""The solvers the package calls, their names, and the options each program sets.

One registry below every layer that solves something (the per-step controllers, the
horizon program, the MPC, the studies), so a name or an option is written once and
every validation reads its list from here. Two programs, two option tables per
solver, on purpose:

- the **per-step** program (7 variables, one solve per control step, warm-started):
  tolerances at the level the tube and the constraint need, and iteration limits
  that only bound a step which will fail anyway (then the fallback);
- the **horizon** program (thousands of variables, one long solve): tolerances that
  resolve ~1e-9 of J, and limits to match its size.

No I/O here; importing it loads only pydrake's solver bindings.
"""

from __future__ import annotations

from collections.abc import Mapping

from pydrake.solvers import ClarabelSolver, OsqpSolver, SolverOptions

#: ``sqp-daqp``: our own SQP on daqp (:mod:`~drake_constrained.maths.step_sqp`),
#: compiled evaluation, for the ``plane`` and ``point`` kinds.
FAST_SOLVER = "sqp-daqp"
#: ``controller.solver`` of the SQP: Drake's SNOPT and IPOPT, and our own.
STEP_SOLVERS = ("snopt", "ipopt", FAST_SOLVER)
#: ``controller.qp_solver``: ``daqp`` is one direct call of the dense active-set
#: solver without MathematicalProgram (OSQP and Clarabel are its references).
QP_SOLVERS = ("osqp", "clarabel", "daqp")
#: The horizon program's solvers (``optimal --solver``, the MPC's ``controller.solver``).
HORIZON_SOLVERS = ("ipopt", "snopt")

#: SNOPT's info 3, "requested accuracy could not be achieved": Drake reports it as
#: success; the step is accepted and counted as ``StepStatus.INACCURATE``.
SNOPT_INACCURATE = 3

#: SNOPT on the per-step program. Why these values:
#: - "Major feasibility tolerance" 1e-9: the tube is 1e-3 m wide and the plane
#:   constraint should hold to well below a micrometre; SNOPT measures nonlinear
#:   violations in the rows' units (m), so 1e-9 m keeps f ~1e-9 m and the tube
#:   exact to 1e-6 of its width. The rows are O(1e-2) m/(rad/s) in x, so this
#:   is ~1e-7 relative: reachable in double precision.
#: - "Major optimality tolerance" 1e-6: the scaled w_k gradient in x is
#:   ~s T |grad w_k| ~ 3e-3, so 1e-6 (relative; SNOPT scales it by the
#:   multipliers) still resolves the alpha-near-1 trade-off to ~3 digits. 1e-7
#:   was tried: on case II at alpha = 1, where w_k sits at its peak and only the
#:   1e-4 regulariser curves the objective, SNOPT then stops with info 41
#:   ("current point cannot be improved") at the path's corners (t = 30 s),
#:   i.e. it asks for more than double precision gives; W_k and W_r agree to
#:   <1e-3 between the two settings.
#: - "Verify level" -1: our gradients are checked by the tests; SNOPT's own check
#:   costs n extra evaluations per solve.
#: - Iteration limits: a warm-started step converges in a few majors; the limits
#:   only bound the time of a step that will fail anyway (then the fallback).
#: - "Major print level" / "Minor print level" 0: SNOPT formats its iteration log
#:   even though Drake opens no print file; at 0 it does not. Output only: the
#:   commands are bit-for-bit the same (case I and II, alpha 0, 0.5, 1), and a
#:   cold 7-variable solve takes 1.41 ms instead of 1.58 (``benchmarks/README.md``).
STEP_SNOPT_OPTIONS: dict[str, float | int] = {
    "Major feasibility tolerance": 1e-9,
    "Major optimality tolerance": 1e-6,
    "Minor feasibility tolerance": 1e-9,
    "Verify level": -1,
    "Major iterations limit": 200,
    "Iterations limit": 2000,
    "Major print level": 0,
    "Minor print level": 0,
}

#: IPOPT on the per-step program: the same accuracy targets, no console output.
STEP_IPOPT_OPTIONS: dict[str, float | int | str] = {
    "tol": 1e-8,
    "constr_viol_tol": 1e-9,
    "acceptable_tol": 1e-7,
    "max_iter": 500,
    "print_level": 0,
    "sb": "yes",
}

#: IPOPT on the horizon program: limited-memory Hessian (Drake's wrapper has no
#: exact one), tolerances that resolve ~1e-9 of J, bounds relaxed by at most 1e-11
#: (relative). With the L-BFGS Hessian the dual infeasibility stalls near 1e-7 long
#: after J has settled (case I, 40 s: J constant to 1e-14 from iterate 50 of 90+),
#: so a point counts as acceptable when J changes by < 1e-12 (relative) over 5
#: iterations.
HORIZON_IPOPT_OPTIONS: dict[str, float | int | str] = {
    "tol": 1e-9,
    "constr_viol_tol": 1e-10,
    "acceptable_tol": 1e-6,
    "acceptable_iter": 5,
    "acceptable_constr_viol_tol": 1e-10,
    "acceptable_obj_change_tol": 1e-12,
    "bound_relax_factor": 1e-11,
    "hessian_approximation": "limited-memory",
    "limited_memory_max_history": 20,
    "max_iter": 3000,
    "print_level": 0,
    "sb": "yes",
}

#: SNOPT on the horizon program (the independent check on short horizons: it needs
#: few free variables): an order tighter than the per-step table, since a horizon's
#: J differences are ~1e-9 of J, and limits for thousands of variables.
HORIZON_SNOPT_OPTIONS: dict[str, float | int] = {
    "Major feasibility tolerance": 1e-10,
    "Major optimality tolerance": 1e-9,
    "Minor feasibility tolerance": 1e-10,
    "Verify level": -1,
    "Major iterations limit": 3000,
    "Iterations limit": 200000,
    "Superbasics limit": 20000,
    "Major print level": 0,
    "Minor print level": 0,
}

#: SNOPT on the slices of the cheap family search (a controller's initialisation,
#: issue 22): the horizon table with the per-step table's optimality tolerance and
#: a short iteration limit. The ridges it follows are ranked, not polished: a third
#: fewer evaluations per slice, the ridge values within 1e-8 relative and the
#: configurations within 1e-4 rad of the horizon table's (case I, alpha 0.5, 40 s);
#: a random restart that has not converged in 100 majors is dropped (one on
#: panda_surgery took 1.5 s of the search's 2 s before it failed anyway).
CHEAP_SLICE_SNOPT_OPTIONS: dict[str, float | int] = {
    **HORIZON_SNOPT_OPTIONS,
    "Major optimality tolerance": 1e-6,
    "Major iterations limit": 100,
    "Iterations limit": 10000,
}

#: daqp's primal feasibility tolerance (its default 1e-6 m/s is OSQP's loose level).
DAQP_PRIMAL_TOLERANCE = 1e-10

#: OSQP on the per-step QP. The tube is delta = 1 mm wide in position, i.e.
#: delta / T = 0.1 m/s in the velocity units of (39'); OSQP's default eps_abs =
#: eps_rel = 1e-3 would allow a 1e-3 m/s (10 um per step) violation of the tube rows
#: and of the constraint row A x = -k_c f, i.e. drift off the plane. 1e-6 keeps both
#: at the micrometre level per second. Polishing (on) then solves the KKT system of
#: the active set exactly: the optimum of this LP-like QP lies on the boundary (tube
#: faces, speed bounds), where ADMM alone converges slowly and polishing gives
#: ~1e-10 accuracy. Termination is checked every 5 iterations instead of 25 (each
#: check is cheap for 7 variables), which saves iterations.
OSQP_OPTIONS = {
    "eps_abs": 1e-6,
    "eps_rel": 1e-6,
    "polishing": 1,
    "check_termination": 5,
    "max_iter": 10000,
}
#: Clarabel's interior point converges quadratically near the optimum; its
#: defaults (1e-8) are already tight, set here so that they are visible.
CLARABEL_OPTIONS = {"tol_gap_abs": 1e-8, "tol_gap_rel": 1e-8, "tol_feas": 1e-8}


def solver_options(
    solver_id, table: Mapping[str, float | int | str], **extra: float | int | str
) -> SolverOptions:
    """``SolverOptions`` with every entry of ``table`` (and ``extra``) for one solver."""
    options = SolverOptions()
    for key, value in {**table, **extra}.items():
        options.SetOption(solver_id, key, value)
    return options


def qp_solver_options(qp_solver: str) -> SolverOptions:
    """The per-step QP's ``SolverOptions`` through MathematicalProgram: OSQP's, else
    Clarabel's (daqp is called directly and takes :data:`DAQP_PRIMAL_TOLERANCE`)."""
    if qp_solver == "osqp":
        return solver_options(OsqpSolver.id(), OSQP_OPTIONS)
    return solver_options(ClarabelSolver.id(), CLARABEL_OPTIONS)


def solver_code(result) -> int:
    """SNOPT's info, IPOPT's status, or the SolutionResult, as an int."""
    details = result.get_solver_details()
    for attribute in ("info", "status"):
        if hasattr(details, attribute):
            return int(getattr(details, attribute))
    return int(result.get_solution_result())
