"""The dynamic loop's cost against the ideal loop's, and what its plant step costs.

    .venv/bin/python benchmarks/dynamic_loop.py [--duration S] [--rounds N] [--json FILE]

Part 1, closed loop (case I, ``--duration`` 40 s): the CPU time of ``simulate()``
(``time.process_time``) and its ``wall_time_s`` (building the diagram included)
of the kinematic controller (Table 2 exp. 1) and of the SQP on ``sqp-daqp``,
each with the ``ideal``, ``dynamic`` (Drake's servo) and ``dynamic-python``
(the Python servo before) loop, in rotation over ``--rounds`` rounds; the table
shows medians over rounds, each dynamic run's ratio to the ideal run of the same
round, and "rest": the wall time less the sum of the controller's step times
(the loop, monitor, loggers, Simulator and the diagram's building). A bare
``DoDifferentialInverseKinematics`` call is timed after each round
(benchmarks/step_time.py), so the figures can be read against it.

Part 2, the loop alone (no controller; a constant command of 0.05 rad/s per
joint from theta(0), 5 s): the cost of one plant step [us] of the dynamic loop as
built (no SceneGraph, SAP, unsampled output ports), with each of Drake's
other defaults put back, on TAMSI, without its two loggers, as built before
issue 24's seventh session (a third logger, of the applied torque, and B^+ = I as
a gain), of the plant alone (no servo; gravity off, so the arm stays at rest off
its limits), of a trivial discrete system at 1 kHz (the Simulator's own cost
per step), and at a 2 ms plant step.
Variants in rotation, best of ``--rounds``.

Part 3, the plant's step broken down (the plant alone, no servo, a zero torque,
5 s; us per plant step, best of ``--rounds``): each discrete approximation
(``lagged``, the one built, ``sap``, ``similar``, ``tamsi``), without the joint
limits (set to +-inf before the plant is finalised: SAP then has no limit
constraint), with gravity (the arm falls onto its limits: SAP's limit
constraints become active), with sampled output ports; and what the closed loop
adds per plant step beside it: the servo's ``InverseDynamics`` (its own
plant context, one inverse-dynamics pass per step), the loop's two 1 kHz loggers
(three before issue 24's seventh session),
and a Python ``Simulator`` monitor that returns at once (what
``DivergenceStop`` cost between control samples while it was the Simulator's
monitor; ``simulate`` now checks at the control samples only, a publish event
at T: systems/divergence.py).

Part 4 (``--approximations``): what each discrete approximation would change in
the closed loop (case I, ``--duration``, kinematic exp. 1 and ``sqp-daqp``, the
plant built by ``simulate`` with each approximation in turn: Baxter's arm has no
collision geometry and no SceneGraph, so only the joint limits are constraints):
the run's CPU time (best of ``--rounds``), the largest |theta - theta_lagged|
[rad] against the run as built, tracking and saturation figures.

Parts 2 and 3 give CPU time per plant step (``time.process_time`` around
``AdvanceTo``; wall time before issue 24's seventh session). The machine is
shared: the load average before and after is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

CONTROLLERS = {
    "kinematic (Table 2 exp. 1)": {
        "controller.kind": "kinematic",
        "controller.K_k": 0.0,
        "controller.K_r": 0.0,
    },
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
}
LOOPS = ("ideal", "dynamic", "dynamic-python")

#: Part 2's variants: add_dynamic_loop's keyword options (and the plant step).
VARIANTS = {
    "as built": {},
    "+ SceneGraph": {"scene_graph": True},
    "+ sampled output ports": {"sampled_output_ports": True},
    "TAMSI": {"discrete_approximation": "tamsi"},
    "Drake's defaults (SceneGraph, sampled)": {"scene_graph": True, "sampled_output_ports": True},
    "as built, no loggers": {"_loggers": False},
    "as built, 3 loggers and B^+ (before)": {"_before": True},
    "as built, dt = 2 ms": {"_time_step": 0.002},
}


def closed_loop(duration: float, rounds: int) -> dict:
    from step_time import bare_diffik, run_closed_loop

    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate

    base = load_scenario("case1", {"duration": duration})
    arm = load_arm(base.robot)
    diffik = base.with_overrides({"controller.kind": "diffik"})
    states = run_closed_loop(diffik, arm)
    # Compile every kernel first (a fresh process compiles on its first run).
    for overrides in CONTROLLERS.values():
        simulate(scenario=base.with_overrides({**overrides, "duration": 0.1}), arm=arm)
    walls = {(c, loop): [] for c in CONTROLLERS for loop in LOOPS}
    rests = {(c, loop): [] for c in CONTROLLERS for loop in LOOPS}
    cpus = {(c, loop): [] for c in CONTROLLERS for loop in LOOPS}
    summaries = {}
    bare = []
    for round_ in range(rounds):
        for name, overrides in CONTROLLERS.items():
            for loop in LOOPS:
                scenario = base.with_overrides({**overrides, "internal_loop.kind": loop})
                start = time.process_time()
                result = simulate(scenario=scenario, arm=arm)
                cpus[(name, loop)].append(time.process_time() - start)
                walls[(name, loop)].append(result.wall_time_s)
                # What is not the controller's compute(): the loop, monitor, loggers,
                # the Simulator, building the diagram.
                rests[(name, loop)].append(result.wall_time_s - float(np.sum(result.status[:, 2])))
                summaries[(name, loop)] = result.summary
        wall, _ = bare_diffik(diffik, arm, states["theta"], states["t"])
        bare.append(float(np.median(wall)))
        print(f"round {round_ + 1} of {rounds} done", flush=True)
    rows = {}
    for name in CONTROLLERS:
        ideal = np.array(walls[(name, "ideal")])
        ideal_cpu = np.array(cpus[(name, "ideal")])
        for loop in LOOPS:
            w = np.array(walls[(name, loop)])
            c = np.array(cpus[(name, loop)])
            s = summaries[(name, loop)]
            rows[f"{name} / {loop}"] = {
                "cpu_s_median": float(np.median(c)),
                "cpu_ratio_to_ideal_median": float(np.median(c / ideal_cpu)),
                "wall_s_median": float(np.median(w)),
                "rest_s_median": float(np.median(rests[(name, loop)])),
                "ratio_to_ideal_median": float(np.median(w / ideal)),
                "walls_s": w.tolist(),
                "tracking_error_max_m": s.tracking_error_max_m,
                "constraint_violation_max": s.constraint_violation_max,
                "torque_saturation_fraction": None
                if s.saturation is None
                else s.saturation.fraction,
            }
    return {
        "rows": rows,
        "bare_diffik_median_ms": 1e3 * float(np.median(bare)),
        "steps": base.steps,
    }


def loop_alone(options: dict, seconds: float = 5.0) -> float:
    """us per plant step of the dynamic loop alone under a constant command."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_constrained.maths.robot import BAXTER_RIGHT_ARM, PAPER_THETA0
    from drake_constrained.systems.internal_loop import add_dynamic_loop

    options = dict(options)
    loggers = options.pop("_loggers", True)
    before = options.pop("_before", False)
    dt = options.pop("_time_step", 0.001)
    builder = DiagramBuilder()
    loop = add_dynamic_loop(
        builder, BAXTER_RIGHT_ARM, np.array(PAPER_THETA0), time_step=dt, servo_gain=100.0, **options
    )
    if not loggers:
        for logger in loop.servo[:2]:
            builder.RemoveSystem(logger)
    if before:  # the loop as built before: B^+ = I as a gain, the applied torque logged
        from pydrake.systems.primitives import LogVectorOutput, MatrixGain

        systems = {system.get_name(): system for system in builder.GetSystems()}
        gain = builder.AddSystem(MatrixGain(np.eye(7)))
        builder.Connect(
            systems["servo_inverse_dynamics"].get_output_port_generalized_force(),
            gain.get_input_port(),
        )
        LogVectorOutput(gain.get_output_port(), builder, dt)
        LogVectorOutput(systems["servo_saturation"].get_output_port(), builder, dt)
    command = builder.AddSystem(ConstantVectorSource(np.full(7, 0.05)))
    builder.Connect(command.get_output_port(), loop.theta_dot_d)
    return _per_step(builder.Build(), seconds, dt)


def plant_alone(
    seconds: float = 5.0,
    *,
    approximation: str = "lagged",
    gravity: bool = False,
    limits: bool = True,
    sampled: bool = False,
    inverse_dynamics: bool = False,
    loggers: bool = False,
    python_monitor: bool = False,
) -> float:
    """us per step of the plant alone at 1 ms under a zero torque (part 3)."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import JointIndex
    from pydrake.systems.controllers import InverseDynamics
    from pydrake.systems.framework import DiagramBuilder, EventStatus
    from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

    from drake_constrained.maths.robot import BAXTER_RIGHT_ARM, PAPER_THETA0, load_arm
    from drake_constrained.systems.internal_loop import DISCRETE_APPROXIMATIONS

    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.001))
    plant.set_discrete_contact_approximation(DISCRETE_APPROXIMATIONS[approximation])
    plant.SetUseSampledOutputPorts(sampled)
    if not gravity:
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    finalize = MultibodyPlant.Finalize
    if not limits:

        def without_limits(self, *args):
            for i in range(self.num_joints()):
                joint = self.get_joint(JointIndex(i))
                if joint.num_positions() == 1:
                    joint.set_position_limits([-np.inf], [np.inf])
                    joint.set_velocity_limits([-np.inf], [np.inf])
            return finalize(self, *args)

        MultibodyPlant.Finalize = without_limits
    try:
        arm = load_arm(BAXTER_RIGHT_ARM, plant=plant)
    finally:
        MultibodyPlant.Finalize = finalize
    plant.SetDefaultPositions(arm.full_positions(np.array(PAPER_THETA0)))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_actuators())))
    builder.Connect(zero.get_output_port(), plant.get_actuation_input_port())
    if inverse_dynamics:  # computed and dropped (a logger pulls it), as the servo's
        dynamics = builder.AddSystem(
            InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics)
        )
        acceleration = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_velocities())))
        builder.Connect(
            acceleration.get_output_port(), dynamics.get_input_port_desired_acceleration()
        )
        builder.Connect(plant.get_state_output_port(), dynamics.get_input_port_estimated_state())
        LogVectorOutput(dynamics.get_output_port_generalized_force(), builder, 0.001)
    if loggers:
        for port in (zero.get_output_port(), plant.get_state_output_port()):
            LogVectorOutput(port, builder, 0.001)
    monitor = None
    if python_monitor:

        def monitor(root_context):  # the old stop's test between control samples
            t = root_context.get_time()
            math.isclose(t, round(t / 0.01) * 0.01, rel_tol=1e-9, abs_tol=1e-12)
            return EventStatus.DidNothing()

    return _per_step(builder.Build(), seconds, 0.001, monitor)


#: Part 3's rows: plant_alone's keyword options.
PLANT_VARIANTS = {
    "plant alone (SAP lagged, no gravity)": {},
    "  discrete approximation sap": {"approximation": "sap"},
    "  discrete approximation similar": {"approximation": "similar"},
    "  discrete approximation tamsi": {"approximation": "tamsi"},
    "  no joint limits (no SAP limit constraint)": {"limits": False},
    "  no joint limits, tamsi": {"limits": False, "approximation": "tamsi"},
    "  gravity on (falls onto its limits)": {"gravity": True},
    "  sampled output ports": {"sampled": True},
    "  + the servo's InverseDynamics": {"inverse_dynamics": True},
    "  + the loop's two 1 kHz loggers": {"loggers": True},
    "  + a Python Simulator monitor": {"python_monitor": True},
}


def approximations(duration: float, rounds: int) -> dict:
    """Part 4: each discrete approximation in the closed loop, against ``lagged``."""
    from functools import partial

    from drake_constrained import simulation
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario
    from drake_constrained.systems.internal_loop import DISCRETE_APPROXIMATIONS

    base = load_scenario("case1", {"duration": duration, "internal_loop.kind": "dynamic"})
    arm = load_arm(base.robot)
    built = simulation.add_dynamic_loop
    rows = {}
    try:
        for name, overrides in CONTROLLERS.items():
            scenario = base.with_overrides(overrides)
            reference = None
            # The first run compiles the kernels: a warm-up, then lagged (the loop as
            # built, the reference), then the others.
            simulation.simulate(scenario=scenario.with_overrides({"duration": 0.1}), arm=arm)
            order = ["lagged", *(a for a in DISCRETE_APPROXIMATIONS if a != "lagged")]
            for approximation in order:
                simulation.add_dynamic_loop = partial(built, discrete_approximation=approximation)
                cpu = []
                for _ in range(rounds):
                    start = time.process_time()
                    result = simulation.simulate(scenario=scenario, arm=arm)
                    cpu.append(time.process_time() - start)
                if approximation == "lagged":
                    reference = result.theta
                s = result.summary
                rows[f"{name} / {approximation}"] = {
                    "cpu_s_best": min(cpu),
                    "theta_change_vs_lagged_rad": float(np.abs(result.theta - reference).max())
                    if reference is not None and result.theta.shape == reference.shape
                    else None,
                    "tracking_error_max_m": s.tracking_error_max_m,
                    "constraint_violation_max": s.constraint_violation_max,
                    "torque_saturation_fraction": None
                    if s.saturation is None
                    else s.saturation.fraction,
                }
    finally:
        simulation.add_dynamic_loop = built
    return rows


def trivial(seconds: float = 5.0) -> float:
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, LinearSystem

    builder = DiagramBuilder()
    system = builder.AddSystem(
        LinearSystem(np.eye(14), np.zeros((14, 1)), np.eye(14), np.zeros((14, 1)), 0.001)
    )
    zero = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(zero.get_output_port(), system.get_input_port())
    return _per_step(builder.Build(), seconds, 0.001)


def _per_step(diagram, seconds: float, dt: float, monitor=None) -> float:
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(diagram)
    if monitor is not None:
        simulator.set_monitor(monitor)
    simulator.Initialize()
    # CPU time of the process (Drake steps these diagrams on one thread): on a
    # shared machine far less inflated than the wall time.
    start = time.process_time()
    simulator.AdvanceTo(seconds)
    return 1e6 * (time.process_time() - start) / round(seconds / dt)


def plant_part(report: dict, rounds: int) -> None:
    """Part 3 into ``report``, printed."""
    plant = {name: [] for name in [*PLANT_VARIANTS, "trivial discrete system"]}
    for _ in range(rounds):
        for name, options in PLANT_VARIANTS.items():
            plant[name].append(plant_alone(**options))
        plant["trivial discrete system"].append(trivial())
    report["plant_step_us"] = {name: float(min(v)) for name, v in plant.items()}
    print(f"\nthe plant's step broken down, zero torque, 5 s: us per plant step (best of {rounds})")
    for name, us in report["plant_step_us"].items():
        print(f"  {name:<48}{us:8.1f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="t_f [s] (40)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (3)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the figures")
    parser.add_argument("--skip-closed-loop", action="store_true")
    parser.add_argument("--skip-loop-alone", action="store_true", help="skip part 2")
    parser.add_argument("--skip-plant", action="store_true", help="skip part 3")
    parser.add_argument("--approximations", action="store_true", help="part 4")
    args = parser.parse_args(argv)
    report = {"load_start": list(os.getloadavg()), "cores": len(os.sched_getaffinity(0))}
    print(f"load average {report['load_start']} on {report['cores']} cores", flush=True)
    if not args.skip_closed_loop:
        closed = closed_loop(args.duration, args.rounds)
        report["closed_loop"] = closed
        print(
            f"\ncase I, {args.duration:g} s ({closed['steps']} control steps), "
            f"{args.rounds} rounds; bare diff-IK call "
            f"{closed['bare_diffik_median_ms']:.3f} ms (median)"
        )
        print(
            f"{'controller / loop':<46}{'CPU [s]':>9}{'x ideal':>9}{'wall [s]':>9}"
            f"{'x ideal':>9}{'rest [s]':>9}"
            f"{'track [mm]':>11}{'plane [m]':>11}{'sat.':>8}"
        )
        for name, row in closed["rows"].items():
            sat = row["torque_saturation_fraction"]
            print(
                f"{name:<46}{row['cpu_s_median']:9.3f}{row['cpu_ratio_to_ideal_median']:9.2f}"
                f"{row['wall_s_median']:9.3f}"
                f"{row['ratio_to_ideal_median']:9.2f}{row['rest_s_median']:9.3f}"
                f"{1e3 * row['tracking_error_max_m']:11.4f}"
                f"{row['constraint_violation_max']:11.2e}"
                + (f"{100 * sat:7.2f}%" if sat is not None else f"{'-':>8}")
            )
    if not args.skip_loop_alone:
        figures = {
            name: []
            for name in [*VARIANTS, "plant alone (no servo, no gravity)", "trivial discrete system"]
        }
        for _ in range(args.rounds):
            for name, options in VARIANTS.items():
                figures[name].append(loop_alone(options))
            figures["plant alone (no servo, no gravity)"].append(plant_alone())
            figures["trivial discrete system"].append(trivial())
        report["per_plant_step_us"] = {name: float(min(v)) for name, v in figures.items()}
        print(
            "\nthe dynamic loop alone, constant command, 5 s: us per plant step "
            f"(best of {args.rounds})"
        )
        for name, us in report["per_plant_step_us"].items():
            print(f"  {name:<40}{us:8.1f}")
    if not args.skip_plant:
        plant_part(report, args.rounds)
    if args.approximations:
        rows = approximations(args.duration, args.rounds)
        report["approximations"] = rows
        print(
            f"\neach discrete approximation in the closed loop, case I, {args.duration:g} s"
            f" (CPU best of {args.rounds})"
        )
        print(
            f"{'controller / approximation':<40}{'CPU [s]':>9}{'|dtheta| [rad]':>16}"
            f"{'track [mm]':>11}{'plane [m]':>11}{'sat.':>8}"
        )
        for name, row in rows.items():
            change = row["theta_change_vs_lagged_rad"]
            print(
                f"{name:<40}{row['cpu_s_best']:9.3f}"
                + (f"{change:16.2e}" if change is not None else f"{'-':>16}")
                + f"{1e3 * row['tracking_error_max_m']:11.4f}"
                f"{row['constraint_violation_max']:11.2e}"
                f"{100 * row['torque_saturation_fraction']:7.2f}%"
            )
    report["load_end"] = list(os.getloadavg())
    print(f"\nload average at end: {report['load_end']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
