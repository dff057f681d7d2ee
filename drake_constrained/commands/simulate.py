"""``drake-constrained simulate``: one closed-loop run, written to ``--out``."""

from __future__ import annotations

import sys
import time

from drake_constrained.commands._scenario_args import (
    add_scenario_arguments,
    check_memory,
    finite_number,
    scenario_from_args,
)
from drake_constrained.run_summary import RunSummary

#: Controllers whose gains ``--interactive`` tunes (their gain input ports).
TUNABLE = ("sqp", "qp", "kinematic")


def add_arguments(parser):
    add_scenario_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    view = parser.add_argument_group("visualisation (see docs/visualization.md)")
    view.add_argument(
        "--meshcat",
        action="store_true",
        help="live Meshcat view on localhost (prints the URL); at the end "
        "waits for Enter, or --meshcat-wait seconds",
    )
    view.add_argument(
        "--meshcat-wait",
        type=finite_number("number of seconds", strict=False),
        metavar="S",
        help="with --meshcat (implied): keep the server S seconds after "
        "the run instead of waiting for Enter",
    )
    view.add_argument(
        "--interactive",
        action="store_true",
        help="with --meshcat (implied): sliders in MeshCat's control panel "
        "for the controller's gains (alpha of sqp and qp, K_k and K_r "
        "of kinematic), read by the controller at every step; the run "
        "is paced at real time",
    )
    view.add_argument(
        "--html", metavar="FILE", help="record the run and save a self-contained HTML replay"
    )


def _wait_for_viewer(url: str, seconds: float | None) -> None:
    """Keep the Meshcat server up: S seconds, or until Enter on a terminal."""
    if seconds is not None:
        print(f"Meshcat at {url} for {seconds:g} s", file=sys.stderr)
        time.sleep(seconds)
    elif sys.stdin.isatty():
        input(f"Meshcat at {url}: press Enter to quit ")


def saturation_warning(summary: RunSummary, joint_names) -> str | None:
    """One line when the dynamic loop's servo met its effort limits, else ``None``."""
    saturation = summary.saturation
    if saturation is None or not saturation.fraction:
        return None
    ratios = saturation.max_over_limit
    worst = max(range(len(ratios)), key=ratios.__getitem__)
    return (
        f"warning: torque saturation in {100 * saturation.fraction:.1f} % of plant steps "
        f"({joint_names[worst]} asked for {ratios[worst]:.2f} x its effort limit; "
        f"joint speeds reached {summary.joint_speed_max_over_bound:.2f} x the "
        "bound): this run measures the actuators' limits too"
    )


def figure_writer(result, arm):
    """The figure writer of one run for :func:`~drake_constrained.results.write_simulation`."""
    from drake_constrained.figures.simulation import save_figures

    return lambda out: save_figures(result, out, arm.q_lower, arm.q_upper)


def run(args) -> int:
    from drake_constrained.errors import ValidationError
    from drake_constrained.results import check_output_file, check_output_folder, write_simulation
    from drake_constrained.scenario import check_scenario
    from drake_constrained.simulation import simulate

    scenario = scenario_from_args(args)
    arm = check_scenario(scenario)  # model, names, q0 limits, H: before simulating
    check_output_folder(args.out)  # and where the results go
    check_memory(args, scenario)  # and that the logs fit
    if args.html:
        check_output_file(args.html, "--html")
    show = not args.quiet and sys.stderr.isatty()

    def progress(fraction: float):
        print(f"\r{scenario.name}: {100 * fraction:5.1f} %", end="", file=sys.stderr)

    if args.interactive and scenario.controller.kind not in TUNABLE:
        raise ValidationError(
            "--interactive",
            scenario.controller.kind,
            f"a controller with tunable gains ({', '.join(TUNABLE)})",
        )
    live = args.meshcat or args.meshcat_wait is not None or args.interactive
    extras = []
    view = None
    if live or args.html:
        from drake_constrained.systems.visualization import add_meshcat

        # Recording also when live: the page gets replay controls after the run.
        view = add_meshcat(record=True)
        extras.append(view)
        if live:
            print(f"Meshcat: {view.meshcat.web_url()}", file=sys.stderr)
    if args.interactive:
        from drake_constrained.systems.tuning import add_gain_sliders

        extras.append(add_gain_sliders(view.meshcat))
        print(
            f"gains from the sliders of {view.meshcat.web_url()} (Ctrl-C ends the run)",
            file=sys.stderr,
        )
    try:
        result = simulate(
            scenario=scenario,
            arm=arm,
            progress=progress if show else None,
            extras=extras,
            realtime_rate=1.0 if args.interactive else 0.0,
        )
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM: the CLI's line after the progress
        if show:
            print(file=sys.stderr)
        raise
    if show:
        print(file=sys.stderr)
    if view is not None:
        view.finish()
        if args.html:
            print(f"wrote {view.save_html(args.html)}")
    written = write_simulation(
        result, args.out, figures=None if args.no_plots else figure_writer(result, arm)
    )
    s = result.summary
    print(
        f"{scenario.name} [{s.controller}]: W_k = {s.W_k:.4e} m^3 s, "
        f"W_r = {s.W_r:.4f} m^3 s, tracking error max "
        f"{1e3 * s.tracking_error_max_m:.3f} mm, constraint violation max "
        f"{s.constraint_violation_max:.2e} ({s.constraint_violation_kind}), "
        f"{s.solver_failures} failed steps of {s.steps}"
        + (f", {s.inaccurate_steps} inaccurate" if s.inaccurate_steps else "")
    )
    if s.stopped:
        print(f"stopped at t = {s.stop.at_s:g} s: {s.stop.reason}", file=sys.stderr)
    print(f"wrote {written['summary'].parent}")
    warning = saturation_warning(s, arm.spec.joint_names)
    if warning:
        print(warning, file=sys.stderr)
    if live:
        _wait_for_viewer(view.meshcat.web_url(), args.meshcat_wait)
    return 0
