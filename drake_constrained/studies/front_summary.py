"""What the runs of one front add up to: ``pareto.json``'s content and the comparison rows.

:func:`pareto_summary` turns the records of :func:`~.front.study_runs`' runs (see
:mod:`.sweep`) into the content of ``pareto.json``: the SQP runs flagged
non-dominated or not among themselves (eqs. 43-44), the kinematic points and the
other methods flagged as dominated or not by the SQP runs. :func:`comparison_rows`
gives one row per method (and per variant) of the figures in
:func:`~drake_constrained.simulation.summarize`; :func:`paired_by_alpha` the SQP and
the QP at equal alpha; :func:`optimal_gaps` the SQP against the horizon optimum.
No file is touched here (:mod:`.front_files`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drake_constrained.run_summary import RunSummary
from drake_constrained.studies.dominance import dominated_by, non_dominated
from drake_constrained.studies.front import METHODS, OPTIMAL, RECONFIGURING, is_swept
from drake_constrained.studies.records import STATUS_DEGRADED, Run, record_summary
from drake_constrained.systems.controllers import is_plugin

#: Summary keys (:func:`~drake_constrained.simulation.summarize`) compared per method,
#: with their units.
COMPARISON_FIELDS = {
    "W_k": "m^3 s",
    "W_r": "m^3 s",
    "tracking_error_max_m": "m",
    "tracking_error_rms_m": "m",
    "constraint_violation_max": "m (plane, point) or m/s (body)",
    "solve_time_ms_median": "ms per control step",
    "solve_time_ms_p95": "ms per control step",
    "solver_failures": "failed control steps",
    "inaccurate_steps": "accepted steps the solver flagged inaccurate (SNOPT info 3)",
}

#: How the row "over all alphas" combines the runs' values, per field.
_AGGREGATE = {
    "W_k": np.median,
    "W_r": np.median,
    "tracking_error_max_m": np.max,
    "tracking_error_rms_m": np.median,
    "constraint_violation_max": np.max,
    "solve_time_ms_median": np.median,
    "solve_time_ms_p95": np.max,
    "solver_failures": np.sum,
    "inaccurate_steps": np.sum,
}


def _point(record: dict | None, exclude_degraded: bool = False) -> tuple[float, float]:
    """(W_k, W_r) of a record, NaN for a failed or missing run (and for a degraded
    one when ``exclude_degraded``: it then takes no part in any dominance)."""
    summary = record_summary(record)
    if summary is None or (exclude_degraded and _degraded(record)):
        return (float("nan"), float("nan"))
    return (float(summary.W_k), float(summary.W_r))


def _degraded(record: dict | None) -> bool:
    """Whether the run used the fallback at some step (or left its limits):
    its point is not the method's own result everywhere."""
    if record is None:
        return False
    summary = record_summary(record)
    return record.get("status") == STATUS_DEGRADED or (summary is not None and summary.degraded)


def _status(record: dict | None) -> str:
    return "missing" if record is None else record["status"]


def _run_fields(run: Run, record: dict | None) -> dict:
    """What an entry of ``pareto.json`` says of its run's outcome: degraded, status,
    its id and its error (None when it has none)."""
    return {
        "degraded": _degraded(record),
        "status": _status(record),
        "id": run.id,
        "error": record.get("error") if record else None,
    }


def _values(record: dict | None) -> tuple[float | None, float | None]:
    """(W_k, W_r) as reported (None for a failed run), degraded or not."""
    W_k, W_r = _point(record)
    return _finite_or_none(W_k), _finite_or_none(W_r)


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _alpha_entries(
    runs: Sequence[Run], records: dict[str, dict], method: str, exclude_degraded: bool = False
) -> list[dict]:
    chosen = [r for r in runs if r.label["method"] == method]
    points = np.array([_point(records.get(r.id), exclude_degraded) for r in chosen]).reshape(-1, 2)
    front = non_dominated(points)
    entries = []
    for run, on_front in zip(chosen, front, strict=True):
        entries.append(_entry(run, records.get(run.id), "alpha", "non_dominated", bool(on_front)))
    return entries


def _entry(run: Run, record: dict | None, label: str, flag: str, flagged: bool) -> dict:
    """One run's entry: its label's ``label`` (alpha, or the method), W_k and W_r
    [m^3 s], ``flag`` = ``flagged`` (on the front, or dominated), then the run's
    fields (:func:`_run_fields`), in that order."""
    W_k, W_r = _values(record)
    return {
        label: run.label[label],
        "W_k": W_k,
        "W_r": W_r,
        flag: flagged,
        **_run_fields(run, record),
    }


def _counts(entries: list[dict], exclude_degraded: bool = False) -> dict:
    ok = [e for e in entries if e["W_k"] is not None]
    front = [e["alpha"] for e in entries if e["non_dominated"]]
    degraded = [e for e in ok if e["degraded"]]
    excluded = len(degraded) if exclude_degraded else 0
    return {
        "n_non_dominated": len(front),
        "n_dominated": len(ok) - len(front) - excluded,
        "n_failed": len(entries) - len(ok),
        "n_degraded": len(degraded),
        "n_excluded_degraded": excluded,
        "front_alphas": front,
        "front_alpha_range": [min(front), max(front)] if front else None,
    }


def pareto_summary(
    runs: Sequence[Run], records: dict[str, dict], settings: dict, exclude_degraded: bool = False
) -> dict:
    """The content of ``pareto.json`` (see the module docstring).

    ``runs``/``n_*`` refer to the SQP alpha runs; ``kinematic`` and ``baselines``
    are flagged ``dominated`` against those runs (users' controllers run once are
    baselines too); ``qp`` holds the QP alpha runs with their own front and
    ``dominated_by_sqp``, and ``swept`` the same for each user's swept controller.
    Every entry says whether its run is ``degraded`` (the fallback replaced some
    steps). With ``exclude_degraded`` such runs keep their values but take no part
    in any dominance: never on a front, dominating nothing, ``dominated`` None.
    """
    sqp = _alpha_entries(runs, records, "sqp", exclude_degraded)
    sqp_points = np.array([_point(records.get(e["id"]), exclude_degraded) for e in sqp]).reshape(
        -1, 2
    )

    def against_sqp(points: np.ndarray) -> list[bool | None]:
        if not sqp or points.size == 0:
            return [None] * len(points)
        return [bool(d) for d in dominated_by(points, sqp_points)]

    def dominance(ids: list[str]) -> list[bool | None]:
        """Dominated by an SQP run, per run id; None where the run has no point."""
        points = np.array([_point(records.get(i), exclude_degraded) for i in ids]).reshape(-1, 2)
        return [
            dominated if np.isfinite(point[0]) else None
            for point, dominated in zip(points, against_sqp(points), strict=True)
        ]

    kinematic = []
    chosen = [r for r in runs if r.label["method"] == "kinematic"]
    for run, dominated in zip(chosen, dominance([r.id for r in chosen]), strict=True):
        record = records.get(run.id)
        W_k, W_r = _values(record)
        kinematic.append(
            {
                "experiment": run.label["experiment"],
                "K_k": run.label["K_k"],
                "K_r": run.label["K_r"],
                "W_k": W_k,
                "W_r": W_r,
                "dominated": dominated,
                "degraded": _degraded(record),
                "status": _status(record),
                "id": run.id,
            }
        )
    qp = _alpha_entries(runs, records, "qp", exclude_degraded)
    for entry, dominated in zip(qp, dominance([e["id"] for e in qp]), strict=True):
        entry["dominated_by_sqp"] = dominated
    swept = {}
    for method in dict.fromkeys(r.label["method"] for r in runs):
        if (is_plugin(method) and is_swept(method)) or method in RECONFIGURING:
            entries = _alpha_entries(runs, records, method, exclude_degraded)
            for entry, dominated in zip(
                entries, dominance([e["id"] for e in entries]), strict=True
            ):
                entry["dominated_by_sqp"] = dominated
            swept[method] = {"runs": entries, **_counts(entries, exclude_degraded)}
    baselines = []
    chosen = [
        r
        for r in runs
        if r.label["method"] in ("diffik", "diffik-constrained")
        or (is_plugin(r.label["method"]) and not is_swept(r.label["method"]))
    ]
    for run, dominated in zip(chosen, dominance([r.id for r in chosen]), strict=True):
        baselines.append(_entry(run, records.get(run.id), "method", "dominated", dominated))
    summary = {"runs": sqp, "kinematic": kinematic, **_counts(sqp, exclude_degraded)}
    summary["exclude_degraded"] = bool(exclude_degraded)
    optimum = _optimal_entries(runs, records, settings)
    if optimum:
        summary["optimal"] = optimum
    summary["n_kinematic_dominated"] = sum(1 for e in kinematic if e["dominated"])
    if qp:
        summary["qp"] = qp
        summary["qp_counts"] = _counts(qp, exclude_degraded)
    if baselines:
        summary["baselines"] = baselines
    if swept:
        summary["swept"] = swept
    summary["settings"] = settings
    return summary


def _optimal_entries(runs: Sequence[Run], records: dict[str, dict], settings: dict) -> list[dict]:
    """The optimal runs with their gap to the SQP (from the replay's summary)."""
    entries = _alpha_entries(runs, records, OPTIMAL)
    duration = settings.get("scenario", {}).get("duration")
    for entry in entries:
        s = record_summary(records.get(entry["id"]))
        keys = (
            "objective",
            "sqp_objective",
            "gain_over_sqp",
            "sqp_W_k",
            "sqp_W_r",
            "solver_status",
            "optimal_wall_time_s",
            "upper_bound",
            "gap_to_bound",
            "search",
            "start",
            "weights",
        )
        entry.update({key: None if s is None else s.study.get(key) for key in keys})
        horizon = s.settings["duration"] if s else None
        entry["horizon_s"] = horizon
        # Only an optimum over the whole task belongs on the task's front.
        entry["same_task"] = (
            horizon is not None and duration is not None and abs(horizon - duration) < 1e-9
        )
    return entries


def optimal_gaps(summary: dict) -> list[dict]:
    """Per alpha of the optimal runs: W_k, W_r [m^3 s] of the SQP and of the optimum,
    J of each (the SQP program's weights) and the SQP's gap to the optimum [%]."""
    gaps = []
    for e in summary.get("optimal", []):
        if e.get("objective") is None:
            continue
        bound = e.get("upper_bound")
        gaps.append(
            {
                "alpha": e["alpha"],
                "horizon_s": e["horizon_s"],
                "sqp_W_k": e["sqp_W_k"],
                "sqp_W_r": e["sqp_W_r"],
                "optimal_W_k": e["W_k"],
                "optimal_W_r": e["W_r"],
                "sqp_objective": e["sqp_objective"],
                "optimal_objective": e["objective"],
                "gap_percent": 100.0 * e["gain_over_sqp"],
                "upper_bound": bound,
                "gap_to_bound_percent": None
                if e.get("gap_to_bound") is None
                else 100.0 * e["gap_to_bound"],
                "search": e.get("search"),
                "start": e.get("start"),
                "dominates": dominated_greedy_points(summary, e) if e.get("same_task") else [],
                "solver_status": e["solver_status"],
                "wall_time_s": e["optimal_wall_time_s"],
            }
        )
    return gaps


def dominated_greedy_points(summary: dict, entry: dict) -> list[str]:
    """The per-step points of the study (SQP alphas, kinematic experiments, QP alphas,
    the baselines) that the optimum ``entry`` (W_k, W_r) dominates (eqs. 43-44)."""
    from drake_constrained.studies.dominance import dominates

    point = (entry["W_k"], entry["W_r"])
    out = []
    for key, name in (("runs", "SQP"), ("qp", "QP")):
        alphas = [
            e["alpha"]
            for e in summary.get(key, [])
            if e.get("W_k") is not None and dominates(point, (e["W_k"], e["W_r"]))
        ]
        if alphas:
            out.append(f"{name} alpha {_alpha_ranges(alphas)}")
    for e in summary.get("kinematic", []):
        if e.get("W_k") is not None and dominates(point, (e["W_k"], e["W_r"])):
            out.append(f"kinematic exp. {e['experiment']}")
    for e in summary.get("baselines", []):
        if e.get("W_k") is not None and dominates(point, (e["W_k"], e["W_r"])):
            out.append(e["method"])
    return out


def _alpha_ranges(alphas: list[float]) -> str:
    """[0, 0.1, 0.2, 0.5] -> "0-0.2, 0.5" on the study's own grid (consecutive runs)."""
    alphas = sorted(alphas)
    if len(alphas) == 1:
        return f"{alphas[0]:g}"
    steps = np.diff(alphas)
    unit = steps.min() if len(steps) else 0
    groups, first = [], alphas[0]
    for previous, current in zip(alphas, alphas[1:], strict=False):
        if current - previous > unit * 1.5:
            groups.append((first, previous))
            first = current
    groups.append((first, alphas[-1]))
    return ", ".join(f"{a:g}" if a == b else f"{a:g}-{b:g}" for a, b in groups)


def _row(method: str, variant: str, records: Sequence[dict | None]) -> dict:
    done = [s for s in map(record_summary, records) if s is not None]
    row = {
        "method": method,
        "variant": variant,
        "runs": len(records),
        "runs_failed": len(records) - len(done),
    }
    for name, combine in _AGGREGATE.items():
        values = [getattr(d, name) for d in done]
        if not values:
            row[name] = None
        elif len(values) == 1:
            row[name] = values[0]
        else:
            row[name] = combine(np.asarray(values, dtype=float)).item()
    if done:
        row["constraint_violation_kind"] = done[0].constraint_violation_kind
    errors = [r.get("error") for r in records if r is not None and r.get("error")]
    if errors:
        row["error"] = errors[0]
    return row


def comparison_rows(runs: Sequence[Run], records: dict[str, dict]) -> list[dict]:
    """One row per method and variant: alpha = 0, alpha = 1 and all alphas for the
    swept methods (medians of W and RMS error, maxima of error, violation and p95
    solve time, sum of failed steps), one per Table 2 gain set, one per baseline.
    """
    rows = []
    present = dict.fromkeys(r.label["method"] for r in runs)
    methods = [m for m in METHODS if m in present] + [m for m in present if is_plugin(m)]
    for method in methods:
        chosen = [r for r in runs if r.label["method"] == method]
        if is_swept(method) or method == OPTIMAL:
            by_alpha = {r.label["alpha"]: records.get(r.id) for r in chosen}
            for alpha in (0.0, 1.0):
                if alpha in by_alpha:
                    rows.append(_row(method, f"alpha = {alpha:g}", [by_alpha[alpha]]))
            rows.append(_row(method, f"all {len(chosen)} alphas", list(by_alpha.values())))
        elif method == "kinematic":
            for run in chosen:
                label = run.label
                rows.append(
                    _row(
                        method,
                        f"Table 2 exp. {label['experiment']} "
                        f"(K_k = {label['K_k']:g}, K_r = {label['K_r']:g})",
                        [records.get(run.id)],
                    )
                )
        else:
            rows.append(_row(method, "", [records.get(r.id) for r in chosen]))
    return rows


def paired_by_alpha(
    runs: Sequence[Run], records: dict[str, dict], first: str = "sqp", second: str = "qp"
) -> list[dict]:
    """Two swept methods point by point at equal alpha (both finished, else skipped).

    Each entry: ``alpha``, ``W_k``/``W_r`` of each [m^3 s], ``dW_k``/``dW_r`` the
    second's relative difference to the first's, and each one's median step [ms].
    """

    def by_alpha(method: str) -> dict[float, RunSummary]:
        summaries = {
            r.label["alpha"]: record_summary(records.get(r.id))
            for r in runs
            if r.label["method"] == method
        }
        return {alpha: s for alpha, s in summaries.items() if s is not None}

    a, b = by_alpha(first), by_alpha(second)
    pairs = []
    for alpha in sorted(set(a) & set(b)):
        sa, sb = a[alpha], b[alpha]
        pairs.append(
            {
                "alpha": alpha,
                f"{first}_W_k": sa.W_k,
                f"{second}_W_k": sb.W_k,
                f"{first}_W_r": sa.W_r,
                f"{second}_W_r": sb.W_r,
                "dW_k": (sb.W_k - sa.W_k) / sa.W_k if sa.W_k else None,
                "dW_r": (sb.W_r - sa.W_r) / sa.W_r if sa.W_r else None,
                f"{first}_step_ms_median": sa.solve_time_ms_median,
                f"{second}_step_ms_median": sb.solve_time_ms_median,
            }
        )
    return pairs
