"""What the servo's torque rows cost per step behind Drake's servo.

    .venv/bin/python benchmarks/servo_rows_cost.py [--duration S] [--rounds N]

Case I, alpha 0.5, ``internal_loop.kind: dynamic``: the per-step solve time
(``status[:, 2]`` of the simulation, the wall time around ``compute()``) of the QP
and ``sqp-daqp`` with the torque rows (laws/servo_torque.py: as ``simulate`` runs
them) and without (the prediction, rate limit, braking and look-ahead only, as
before them), as medians [us] and their ratio, in rotation within one process
(``--rounds``), so the machine's drift hits both alike. The machine is shared:
the ratios mean more than the times. ``--before`` adds a third column: the rows as
they were built until issue 24's eighth session (M and C v from Drake through
pybind, the gravity kernel twice, numpy products; now one compiled call,
maths/dynamics.py), monkeypatched in, so before and after come from one run.

``--profile`` instead: the median wall time [us] of each piece of a step (case I,
alpha 0.5, ``--duration``; the ideal and the dynamic loop), each piece's function
wrapped by a timer (~0.3 us each), and the share of the step they leave (the
law's own Python, the SQP kernel). Pieces the package does not have are skipped,
so the script also profiles an older tree (``PYTHONPATH=<its root>``).
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np

from drake_constrained.laws.servo_torque import ServoTorque, TorqueRows
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.base import OptimiserSystem

METHODS = {
    "qp": {"controller.kind": "qp"},
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
}


def _old_rows_for(self, theta, v1, theta_0, period):
    """The rows before issue 24's eighth session: M and C v from Drake (the state
    set, two pybind calls), the gravity kernel twice, numpy products."""
    q1 = theta + self.time_step * v1
    M, bias = self._dynamics(q1, v1)
    L = self.gain * (self._to_actuation @ M[:, self.arm.v_indices])
    b = self._to_actuation @ bias - L @ v1
    g, dg = self.gravity_and_derivative(theta_0)
    G = (period + self.horizon) * dg
    g_lower = np.minimum(-self.gravity_bound - g, 0.0)
    g_upper = np.maximum(self.gravity_bound - g, 0.0)
    return TorqueRows(
        np.vstack([L, G]),
        np.concatenate([-self._bound - b, g_lower]),
        np.concatenate([self._bound - b, g_upper]),
        L.shape[0],
    )


def median_step_us(method: str, duration: float, rows: bool, before: bool = False) -> float:
    overrides = {
        **METHODS[method],
        "controller.alpha": 0.5,
        "internal_loop.kind": "dynamic",
        "duration": duration,
    }
    scenario = load_scenario("case1", overrides)
    original = OptimiserSystem.predict_servo

    def without_rows(self, servo_gain, time_step, effort_limit_scale=None, **rows_settings):
        # The prediction without the torque rows (nor their gravity margin).
        original(self, servo_gain, time_step)

    new = ServoTorque.rows_for
    if not rows:
        OptimiserSystem.predict_servo = without_rows
    if before:
        ServoTorque.rows_for = _old_rows_for
    try:
        result = simulate(scenario=scenario)
    finally:
        OptimiserSystem.predict_servo = original
        ServoTorque.rows_for = new
    return 1e6 * float(np.median(np.asarray(result.status)[:, 2]))


#: (module, class, method) of each piece --profile times.
PIECES = (
    ("drake_constrained.systems.controllers.base", "ControllerSystem", "predicted_step"),
    ("drake_constrained.systems.controllers.base", "ControllerSystem", "previewed_target"),
    ("drake_constrained.laws.servo_torque", "ServoTorque", "rows_for"),
    ("drake_constrained.laws.step_problem", "StepBox", "bounds"),
    ("drake_constrained.laws.step_problem", "StepBox", "limit"),
    ("drake_constrained.laws.step_problem", "Tube", "position_bounds"),
    ("drake_constrained.laws.step_problem", "Tube", "velocity_rows"),
    ("drake_constrained.maths.kinematics", "Kinematics", "at"),
    ("drake_constrained.laws.sqp", "SqpLaw", "_end_effector"),
    ("drake_constrained.laws.sqp", "SqpLaw", "_compute_fast"),
    ("drake_constrained.laws.qp", "QpLaw", "_solve_direct"),
    ("drake_constrained.laws.qp", "QpLaw", "step"),
    ("drake_constrained.laws.sqp", "SqpLaw", "step"),
)


def profile(duration: float) -> None:
    """Print the pieces of one step (module docstring, ``--profile``)."""
    import importlib
    import time

    times: dict[str, list[float]] = {}

    def timed(function, key):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            value = function(*args, **kwargs)
            times.setdefault(key, []).append(time.perf_counter() - start)
            return value

        return wrapper

    for module, owner, name in PIECES:
        cls = getattr(importlib.import_module(module), owner)
        if name in vars(cls):
            setattr(cls, name, timed(vars(cls)[name], f"{owner}.{name}"))
    for method in METHODS:
        for loop in ("ideal", "dynamic"):
            times.clear()
            overrides = {**METHODS[method], "controller.alpha": 0.5, "duration": duration}
            overrides["internal_loop.kind"] = loop
            result = simulate(scenario=load_scenario("case1", overrides))
            steps = np.asarray(result.status)[:, 2]
            pieces = "; ".join(
                f"{key} {1e6 * np.median(value):.1f} (x{len(value) / steps.size:.2f})"
                for key, value in times.items()
            )
            print(f"{method} / {loop}: step {1e6 * np.median(steps):.1f} us; {pieces}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--before", action="store_true", help="also the rows as built before")
    parser.add_argument("--profile", action="store_true", help="the pieces of a step instead")
    args = parser.parse_args(argv)
    if args.profile:
        profile(args.duration)
        return 0
    header = "method     with rows [us]  without [us]  ratio"
    print(header + ("  before [us]  ratio" if args.before else ""), flush=True)
    for method in METHODS:
        ratios, with_, without, old, old_ratios = [], [], [], [], []
        for _ in range(args.rounds):
            a = median_step_us(method, args.duration, True)
            b = median_step_us(method, args.duration, False)
            with_.append(a)
            without.append(b)
            ratios.append(a / b)
            if args.before:
                old.append(median_step_us(method, args.duration, True, before=True))
                old_ratios.append(old[-1] / b)
        line = (
            f"{method:10} {statistics.median(with_):14.0f} {statistics.median(without):13.0f}"
            f"  {statistics.median(ratios):5.2f}"
        )
        if args.before:
            line += f"  {statistics.median(old):11.0f}  {statistics.median(old_ratios):5.2f}"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
