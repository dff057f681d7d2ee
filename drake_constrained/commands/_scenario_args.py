"""Scenario options shared by ``simulate`` and ``pareto``: every setting can be
overridden from the command line, by a named flag or by ``--set KEY=VALUE``."""

from __future__ import annotations

import argparse
from pathlib import Path


def _pair(text: str) -> tuple[float, float]:
    try:
        values = tuple(number(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected K_k,K_r (two numbers), got {text!r}") from None
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"expected K_k,K_r (two numbers), got {text!r}")
    return values


def _controller(text: str) -> str:
    from drake_constrained.scenario_data import CONTROLLER_KINDS
    from drake_constrained.systems.controllers import is_plugin

    # A user's module:Class is imported (if allowed) and checked with the scenario.
    if text not in CONTROLLER_KINDS and not is_plugin(text):
        raise argparse.ArgumentTypeError(
            f"expected one of {', '.join(CONTROLLER_KINDS)}, package.module:Class or "
            f"an installed controller's name, got {text!r}"
        )
    return text


def number(text: str) -> float:
    """A finite number as a scenario file writes it (``0.3``, ``1e-5``, ``.5``:
    :func:`~drake_constrained.scenario.read_number`), or ValueError."""
    from drake_constrained.scenario import read_number

    return read_number(text)


def any_number(text: str) -> float:
    """An argparse type: a finite number (:func:`number`), anything else refused."""
    try:
        return number(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_count(text: str) -> int:
    """An argparse type: an integer >= 1 (workers, starts, families)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def alpha_count(text: str) -> int:
    """An argparse type: a number of alpha values, at least 2 (the grid's two ends)."""
    value = positive_count(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected at least 2 alpha values, got {value}")
    return value


def finite_number(what: str, *, minimum: float = 0.0, strict: bool = True):
    """An argparse type: a finite number > ``minimum`` (>= with ``strict=False``);
    anything else is refused naming ``what`` and the bound."""
    relation = ">" if strict else ">="

    def parse(text: str) -> float:
        try:
            value = number(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        above = value > minimum if strict else value >= minimum
        if not above:
            raise argparse.ArgumentTypeError(
                f"expected a finite {what} {relation} {minimum:g}, got {text!r}"
            )
        return value

    return parse


def add_scenario_arguments(parser: argparse.ArgumentParser, *, controller: bool = True):
    parser.add_argument(
        "--scenario",
        required=True,
        metavar="FILE",
        help="scenario YAML (a bare name is looked up in sims/)",
    )
    if controller:
        parser.add_argument(
            "--controller",
            type=_controller,
            metavar="KIND",
            help="kinematic, sqp, qp, diffik, diffik-constrained, or "
            "an importable package.module:Class",
        )
        gains = parser.add_mutually_exclusive_group()
        gains.add_argument(
            "--gains",
            type=_pair,
            metavar="K_k,K_r",
            help="null-space gains of the kinematic controller",
        )
        gains.add_argument(
            "--table2",
            type=int,
            choices=[1, 2, 3, 4],
            metavar="N",
            help="the paper's Table 2 gains, experiment 1..4",
        )
        parser.add_argument("--alpha", type=any_number, help="weight of w_k, in [0, 1]")
    parser.add_argument("--constraint", choices=["plane", "body", "point", "rcm"])
    parser.add_argument("--internal-loop", choices=["ideal", "dynamic", "dynamic-python"])
    parser.add_argument("--duration", type=any_number, metavar="S", help="t_f [s]")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any scenario setting by dotted path, e.g. controller.delta=0.002 (repeatable)",
    )
    parser.add_argument(
        "--no-memory-check",
        action="store_true",
        help="start a run whose logs may not fit in the available "
        "memory (refused otherwise, before any work)",
    )
    add_allow_import(parser)


def check_memory(args, scenario, runs_at_once: int = 1) -> None:
    """Refuse, before any work, runs whose logs exceed the available memory (unless
    ``--no-memory-check``); print the plan of a long run (one line on stderr)."""
    import sys

    from drake_constrained.run_plan import LONG_RUN_STEPS, check_plan, plan_run

    plan = plan_run(scenario, runs_at_once)
    if not args.no_memory_check:
        check_plan(plan, value=scenario.duration)
    if plan.steps > LONG_RUN_STEPS and not getattr(args, "quiet", False):
        print(f"{scenario.name}: plan: {plan.describe()}", file=sys.stderr)


#: ``--out``'s help for the commands a second call on the same folder resumes.
RESUMABLE_OUT = "output folder (created if missing; reused to resume)"


def add_output_folder(parser: argparse.ArgumentParser, help: str) -> None:
    """``--out DIR`` (required, a :class:`~pathlib.Path`): the command's output folder."""
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help=help)


def add_allow_import(parser: argparse.ArgumentParser) -> None:
    """``--allow-import``: a ``controller.kind`` ``package.module:Class`` may import
    its module (the CLI runs the command inside ``importing_allowed``)."""
    parser.add_argument(
        "--allow-import",
        action="store_true",
        help="let controller.kind = package.module:Class import its "
        "module (importing runs its code; installed entry points "
        "of drake_constrained.controllers need no flag)",
    )


def scenario_from_args(args):
    """The scenario file with the command line's overrides applied and checked."""
    from drake_constrained.laws.kinematic import table2_gains
    from drake_constrained.scenario import load_scenario, parse_override

    overrides: dict[str, object] = {}
    for text in args.set:
        key, value = parse_override(text)
        overrides[key] = value
    named = {
        "controller.kind": getattr(args, "controller", None),
        "controller.alpha": getattr(args, "alpha", None),
        "constraint.kind": args.constraint,
        "internal_loop.kind": args.internal_loop,
        "duration": args.duration,
    }
    if getattr(args, "gains", None) is not None:
        named["controller.K_k"], named["controller.K_r"] = args.gains
    if getattr(args, "table2", None) is not None:
        named["controller.K_k"], named["controller.K_r"] = table2_gains(args.table2)
    overrides.update({k: v for k, v in named.items() if v is not None})
    if args.constraint and args.constraint != "body" and "constraint.H" not in overrides:
        # The file's H may not suit the new kind; take the kind's default then.
        overrides.setdefault("constraint.H", None)
    return load_scenario(
        args.scenario, overrides, allow_import=getattr(args, "allow_import", False)
    )
