"""The paper's comparison on one scenario: which runs make up a front.

The runs (:func:`study_runs`):

- ``sqp`` and ``qp``: the per-step optimisation for alpha = 0, 1/(n-1), ..., 1
  (the paper's second wave of experiments; ``qp`` is the project's QP variant);
- ``kinematic``: kinematic control for the four Table 2 gain sets (first wave);
- ``diffik``, ``diffik-constrained``: one run each (baselines);
- a user's controller, named ``package.module:Class``
  (:mod:`~drake_constrained.systems.controllers`): one run, a baseline, or swept
  over alpha like ``sqp`` and ``qp`` when its class sets ``sweeps_alpha = True``
  (``pareto.json``'s ``swept``: method -> its alpha runs, front and dominance by
  the SQP runs).
- ``optimal`` (opt-in, minutes per run): the horizon optimum of the SQP's program
  chained over the task (:mod:`.optimal`) at a few alphas, with its gap to the
  SQP run of the same alpha (:func:`~.front_summary.optimal_gaps`).

What their records add up to (``pareto.json``, the comparison rows):
:mod:`.front_summary`; the files of one study and its Markdown table:
:mod:`.front_files`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence

from drake_constrained.errors import ValidationError
from drake_constrained.laws.kinematic import TABLE2_GAINS
from drake_constrained.scenario_data import Scenario, to_dict
from drake_constrained.studies.records import Run, make_run
from drake_constrained.systems.controllers import controller_class, is_plugin

#: Methods swept over alpha.
SWEPT_METHODS = ("sqp", "qp")
#: The swept methods with ``controller.reconfigure: auto`` (docs/reconfigure.md):
#: method -> its controller kind. Swept too; their summary is under ``swept``.
RECONFIGURING = {"sqp-reconfigure": "sqp", "qp-reconfigure": "qp"}
#: Methods run once per gain set (kinematic) or once (the baselines).
POINT_METHODS = ("kinematic", "diffik", "diffik-constrained")
#: The horizon optimum (:mod:`.optimal`), at its own (few) alphas.
OPTIMAL = "optimal"
METHODS = SWEPT_METHODS + tuple(RECONFIGURING) + POINT_METHODS + (OPTIMAL,)
#: The paper's Figures 8 and 10.
DEFAULT_METHODS = ("sqp", "kinematic")


def alpha_grid(count: int) -> list[float]:
    """alpha = 0, 1/(count-1), ..., 1 (the paper's 101 values for count = 101)."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 2:
        raise ValidationError("alphas", count, "an integer >= 2 (number of alpha values)")
    return [round(i / (count - 1), 12) for i in range(count)]


def parse_methods(text: str | Iterable[str], *, load: bool = True) -> tuple[str, ...]:
    """``"sqp,qp"`` -> ("sqp", "qp"): ours in the order of :data:`METHODS`, then
    users' ``package.module:Class`` controllers in the order given (each loaded and
    checked, unless ``load`` is false: the names alone)."""
    names = [m.strip() for m in text.split(",")] if isinstance(text, str) else list(text)
    names = [m for m in names if m]
    unknown = [m for m in names if m not in METHODS and not is_plugin(m)]
    if unknown or not names:
        raise ValidationError(
            "methods",
            ",".join(names),
            f"a comma-separated list of {', '.join(METHODS)} or package.module:Class",
        )
    plugins = list(dict.fromkeys(m for m in names if is_plugin(m)))
    for plugin in plugins if load else ():
        try:
            controller_class(plugin)
        except ValidationError as error:
            raise ValidationError("methods", plugin, error.allowed) from None
    return tuple(m for m in METHODS if m in names) + tuple(plugins)


def is_swept(method: str) -> bool:
    """Whether the study runs ``method`` once per alpha (sqp, qp, and a user's
    controller whose class sets ``sweeps_alpha = True``)."""
    return (
        method in SWEPT_METHODS
        or method in RECONFIGURING
        or (is_plugin(method) and bool(getattr(controller_class(method), "sweeps_alpha", False)))
    )


def make_optimal_run(scenario: Scenario, options: dict | None = None) -> Run:
    """The horizon optimum of ``scenario``'s SQP program as a sweep run; ``options``
    (keywords of :func:`~drake_constrained.studies.optimal.solve_scenario`: horizon,
    window, time_limit, ...) are part of its id."""
    options = dict(options or {})
    text = json.dumps(
        {"scenario": to_dict(scenario), "options": options}, sort_keys=True, separators=(",", ":")
    )
    rid = "opt" + hashlib.sha256(text.encode()).hexdigest()[:13]
    return Run(
        rid,
        {"method": OPTIMAL, "alpha": float(scenario.controller.alpha), "options": options},
        scenario,
        optimal_result,
    )


def optimal_result(scenario: Scenario, arm, label: dict):
    """The horizon optimum of ``scenario`` (the global search unless the label's
    options say search=local), replayed, with its bound: how the sweep computes an
    ``optimal`` run (``Run.compute``)."""
    from drake_constrained.studies.search import solve

    return solve(scenario, arm=arm, **label.get("options", {})).result


def study_runs(
    base: Scenario,
    alphas: Sequence[float],
    methods: Sequence[str],
    *,
    optimal_alphas: Sequence[float] | None = None,
    optimal_options: dict | None = None,
) -> list[Run]:
    """The runs of the study of ``base`` (its controller section is overridden);
    ``optimal`` at ``optimal_alphas`` (default ``alphas``) with ``optimal_options``."""
    runs = []
    for method in methods:
        if method == OPTIMAL:
            for alpha in alphas if optimal_alphas is None else optimal_alphas:
                scenario = base.with_overrides(
                    {"controller.kind": "sqp", "controller.alpha": float(alpha)}
                )
                runs.append(make_optimal_run(scenario, optimal_options))
        elif is_swept(method):
            for alpha in alphas:
                overrides = {
                    "controller.kind": RECONFIGURING.get(method, method),
                    "controller.alpha": float(alpha),
                }
                if method in RECONFIGURING:
                    overrides["controller.reconfigure"] = "auto"
                scenario = base.with_overrides(overrides)
                runs.append(make_run(scenario, {"method": method, "alpha": float(alpha)}))
        elif method == "kinematic":
            for experiment, (K_k, K_r) in TABLE2_GAINS.items():
                scenario = base.with_overrides(
                    {"controller.kind": "kinematic", "controller.K_k": K_k, "controller.K_r": K_r}
                )
                runs.append(
                    make_run(
                        scenario,
                        {"method": "kinematic", "experiment": experiment, "K_k": K_k, "K_r": K_r},
                    )
                )
        else:
            scenario = base.with_overrides({"controller.kind": method})
            runs.append(make_run(scenario, {"method": method}))
    return runs


def study_settings(base: Scenario, alphas: Sequence[float], methods: Sequence[str]) -> dict:
    """What defines a study: the base scenario, the alphas and the methods."""
    return {
        "scenario": to_dict(base),
        "alphas": list(alphas),
        "methods": list(methods),
        "table2_gains": {str(k): list(v) for k, v in TABLE2_GAINS.items()},
    }
