"""``report.md`` of ``reproduce``: the paper's section 7 numbers beside ours.

The text is built from the results (:func:`report_markdown`, no I/O); every
statement of agreement or disagreement is computed from the numbers shown, and
each difference comes with the reason we know of (``docs/formulation.md``).
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _mm(values) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in values) + ")"


def _alphas(values) -> str:
    return ", ".join(f"{v:g}" for v in values)


def _ok(entries):
    return [e for e in entries if e["W_k"] is not None]


def _case_table(case: dict, paper: dict, n_alphas: int) -> list[str]:
    s = case["summary"]
    runs = s["runs"]
    ok = _ok(runs)
    front = s["front_alphas"]
    span = s["front_alpha_range"]
    kinematic = s["kinematic"]
    kin_text = "; ".join(
        f"exp. {e['experiment']}: "
        + (
            "failed"
            if e["dominated"] is None
            else "dominated"
            if e["dominated"]
            else "NOT dominated"
        )
        for e in kinematic
    )
    share = f" ({100 * s['n_non_dominated'] / len(ok):.0f} % of finished)" if ok else ""
    rows = [
        (
            "p(0) [mm]",
            _mm(paper["p0_mm"]) + " (real robot)",
            _mm(case["p0_mm"]) + " (model, p_e(theta(0)))",
        ),
        ("alpha runs", f"{paper['runs']}", f"{len(runs)}" + (" (quick)" if n_alphas < 101 else "")),
        ("non-dominated", f"{paper['n_non_dominated']} (22 %)", f"{s['n_non_dominated']}{share}"),
        ("dominated", f"{paper['n_dominated']}", f"{s['n_dominated']}"),
        ("failed runs", "—", f"{s['n_failed']}"),
        (
            "alpha range of the front",
            paper["front"],
            f"[{span[0]:g}, {span[1]:g}]: {_alphas(front)}" if span else "no front",
        ),
        ("kinematic control (Table 2) dominated", paper["kinematic_dominated"], kin_text),
    ]
    if ok:
        W_k = [e["W_k"] for e in ok]
        W_r = [e["W_r"] for e in ok]
        rows.append(("SQP W_k range [m^3 s]", "—", f"{min(W_k):.4e} .. {max(W_k):.4e}"))
        rows.append(("SQP W_r range [m^3 s]", "—", f"{min(W_r):.4f} .. {max(W_r):.4f}"))
    qp = s.get("qp_counts")
    if qp:
        rows.append(
            (
                "QP: non-dominated / dominated / failed (own front)",
                "— (not in paper)",
                f"{qp['n_non_dominated']} / {qp['n_dominated']} / {qp['n_failed']}",
            )
        )
        dominated = [e for e in s["qp"] if e.get("dominated_by_sqp")]
        rows.append(
            ("QP runs dominated by the SQP runs", "—", f"{len(dominated)} of {len(_ok(s['qp']))}")
        )
    for entry in s.get("baselines", []):
        verdict = (
            "failed"
            if entry["dominated"] is None
            else "dominated"
            if entry["dominated"]
            else "NOT dominated"
        )
        rows.append((f"{entry['method']} dominated by the SQP runs", "— (not in paper)", verdict))
    lines = ["| quantity | paper | ours |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return lines


def _differences(case: dict, paper: dict, n_alphas: int) -> list[str]:
    """Bullets: where our case differs from the paper's, and why (as far as we know)."""
    s = case["summary"]
    ok = _ok(s["runs"])
    notes = []
    d = np.asarray(case["p0_mm"]) - np.asarray(paper["p0_mm"])
    notes.append(
        f"**p(0)** differs by {_mm(d)} mm ({np.linalg.norm(d):.1f} mm in all): ours is "
        f"p_e(theta(0)) of the model (`{case['scenario'].robot.model}`, frame "
        f"`{case['scenario'].robot.end_effector_frame}`), the paper's "
        "was read on the real robot (its calibration and end-effector offset). The "
        "desired path is defined around p(0) in both, so this shifts, not changes, the "
        "task."
    )
    if not ok:
        notes.append("**No SQP run finished**: nothing to compare; see the run records.")
        return notes
    fraction = s["n_non_dominated"] / len(ok)
    count = (
        f"**Counts**: {s['n_non_dominated']} non-dominated and {s['n_dominated']} "
        f"dominated of {len(ok)} finished alpha runs against the paper's 22 and 79 "
        f"of 101 ({100 * fraction:.0f} % against 22 %). "
    )
    if n_alphas < 101:
        count += (
            f"With {n_alphas} alpha values (not 101) the counts cannot match the "
            "paper's; only the share and the alpha range can be compared. "
        )
    elif s["n_non_dominated"] == paper["n_non_dominated"]:
        count += "The counts agree. "
    count += (
        "The count is sensitive to settings the paper does not give (the tracking "
        "tube delta, the control period T, the solver's tolerances) and to "
        "near-ties: with w_k ~1e-4 m^3 and w_r ~0.08 m^3 the objective "
        "-alpha w_k - (1 - alpha) w_r is dominated by w_r until alpha is close "
        "to 1, so many alpha runs end at almost the same (W_k, W_r), and round-off "
        "decides whether such a point counts as dominated."
    )
    notes.append(count)
    by_alpha = sorted(ok, key=lambda e: e["alpha"])
    W_k = np.array([e["W_k"] for e in by_alpha])
    W_r = np.array([e["W_r"] for e in by_alpha])
    if len(by_alpha) > 1 and np.all(np.diff(W_k) > 0) and np.all(np.diff(W_r) < 0):
        notes.append(
            "**A strict trade-off**: over our alpha runs W_k rises and W_r falls "
            "strictly with alpha, so no run is worse than another in both objectives and "
            "every finished run is non-dominated. The paper's 79 dominated runs need runs "
            "that lose in both objectives at once (e.g. a different branch taken from the "
            "kink of w_k at theta(0), or solver failures); our per-step solutions are "
            "deterministic, warm-started and take the same branch "
            f"(kink_branch {case['scenario'].controller.kink_branch:+d}) for every alpha."
        )
    elif len(by_alpha) > 1:
        rises = int(np.sum(np.diff(W_k) <= 0))
        falls = int(np.sum(np.diff(W_r) >= 0))
        notes.append(
            f"**Not monotone in alpha**: W_k fails to rise in {rises} and W_r fails to "
            f"fall in {falls} of the {len(by_alpha) - 1} steps between consecutive "
            "alphas: only such runs can be "
            f"beaten in both objectives by another alpha's run, and {s['n_dominated']} "
            "are."
        )
    span = s["front_alpha_range"]
    if span is not None:
        high = span[0] >= 0.5
        front_ok = [e for e in ok if e["non_dominated"]]
        W_r_spread = max(e["W_r"] for e in ok) - min(e["W_r"] for e in ok)
        text = (
            f"**Front at high alpha**: our front spans alpha in [{span[0]:g}, "
            f"{span[1]:g}] ({len(front_ok)} points). "
        )
        if high:
            text += "This agrees with the paper: the front is made of high alpha. "
        else:
            low = [e["alpha"] for e in front_ok if e["alpha"] < 0.5]
            text += (
                f"This does **not** agree with the paper's 'high alpha': front points "
                f"at alpha = {_alphas(low)}. At low alpha the runs keep W_r at its "
                f"highest (W_r spread over all alphas {W_r_spread:.4f} m^3 s) and "
                "nothing at higher alpha reaches that W_r, so they stay "
                "non-dominated by the definition. "
            )
        notes.append(text)
    kinematic = [e for e in s["kinematic"] if e["dominated"] is not None]
    not_dominated = [e for e in kinematic if not e["dominated"]]
    rows = case.get("rows", [])
    sqp_all = next(
        (r for r in rows if r["method"] == "sqp" and r["variant"].startswith("all")), None
    )
    kin_rows = [
        r for r in rows if r["method"] == "kinematic" and r["tracking_error_rms_m"] is not None
    ]
    slack = ""
    if sqp_all and sqp_all["tracking_error_rms_m"] is not None and kin_rows:
        slack = (
            f" Part of the price: the SQP runs use their tracking tube (median error RMS "
            f"{1e3 * sqp_all['tracking_error_rms_m']:.3f} mm, max "
            f"{1e3 * sqp_all['tracking_error_max_m']:.3f} mm over the alphas; "
            f"delta = {1e3 * case['scenario'].controller.delta:g} mm per axis, a "
            "setting the paper does not give) where kinematic control tracks to "
            f"{1e3 * max(r['tracking_error_max_m'] for r in kin_rows):.3f} mm max."
        )
    if kinematic and not not_dominated:
        notes.append(
            f"**Kinematic control**: all {len(kinematic)} Table 2 points are "
            "dominated by SQP runs, as in the paper." + slack
        )
    elif kinematic:
        best_k = max(e["W_k"] for e in ok)
        best_r = max(e["W_r"] for e in ok)
        parts = []
        for e in not_dominated:
            where = []
            if e["W_k"] > best_k:
                where.append(f"W_k {e['W_k']:.4e} > every SQP run's ({best_k:.4e})")
            if e["W_r"] > best_r:
                where.append(f"W_r {e['W_r']:.4f} > every SQP run's ({best_r:.4f})")
            parts.append(
                f"exp. {e['experiment']} (K_k = {e['K_k']:g}, K_r = {e['K_r']:g}"
                f"): " + ("; ".join(where) or "trades off between front points")
            )
        notes.append(
            "**Kinematic control**: not dominated, unlike the paper: "
            + "; ".join(parts)
            + ". The kinematic controller tracks p_d exactly "
            "(no tube) while the SQP runs may leave p_d by up to delta per axis; "
            "where it beats every SQP run in an objective, the per-step SQP "
            "(a one-step look-ahead) does not reach what the integrated "
            "null-space gradient reaches over the whole run."
        )
    return notes


def _optimal_section(case: dict) -> list[str]:
    """The SQP's gap to the horizon optimum and each method's share of the optimum."""
    from drake_constrained.studies.front_files import optimal_gap_markdown
    from drake_constrained.studies.front_summary import optimal_gaps

    s = case["summary"]
    gaps = optimal_gaps(s)
    if not s.get("optimal"):
        return []
    lines = [
        "### The horizon optimum (`--optimal`)",
        "",
        "The per-step SQP's feasible set chained over the horizon and solved as one "
        "program (`drake-constrained optimal`, `studies/optimal.py`): the most any "
        "per-step method can reach in J = alpha W_k + (1 - alpha) W_r under the same "
        "tube, speed bound and limits. The optimum is the best of a global search "
        "over configuration families (`horizon/families.py`, `studies/search.py`: "
        "the SQP's own family and the others reached by reconfiguring starts, "
        "polished), unless the run says `search: local`. gap = J_optimum / J_SQP - 1; "
        "bound: an upper bound on J of every feasible trajectory (every knot's slice "
        "maximum within what the speed bound can reach from theta_0, "
        "`studies/bound.py`), gap to bound = 1 - J_optimum / J_bound: at most that "
        "much is left above the optimum found. dominates: the per-step points the "
        "optimum beats in both W_k and W_r.",
        "",
    ]
    if not gaps:
        return lines + ["No optimal run finished (see the run records).", ""]
    lines += optimal_gap_markdown(gaps) + [""]
    whole = [e for e in s["optimal"] if e.get("same_task") and e.get("objective")]
    if not whole:
        return lines + [
            f"The optimum covers the first {gaps[0]['horizon_s']:g} s only "
            "(`--quick`): the gap is against the SQP over the same horizon; "
            "the shares of the whole task's optimum need the full run.",
            "",
        ]
    if case["scenario"].controller.normalize_indices:
        return lines
    # reproduce --reconfigure: the SQP heading for a better family (docs/reconfigure.md).
    reconfigured = {
        e["alpha"]: e for e in s.get("swept", {}).get("sqp-reconfigure", {}).get("runs", [])
    }
    columns = list(_SHARE_COLUMNS)
    if reconfigured:
        columns.insert(1, "SQP + reconfigure")
    lines += [
        "Share of the achievable J = alpha W_k + (1 - alpha) W_r (the method's J "
        "over the optimum's at each alpha; the last column the optimum's over the "
        "bound):",
        "",
        "| alpha | " + " | ".join(columns) + " | optimum / bound |",
        "|---|" + "---|" * (len(columns) + 1),
    ]
    by_alpha = {e["alpha"]: e for e in s["runs"]}
    qp = {e["alpha"]: e for e in s.get("qp", [])}
    kinematic = {e["experiment"]: e for e in s.get("kinematic", [])}
    baselines = {e["method"]: e for e in s.get("baselines", [])}
    for e in whole:
        alpha, best = e["alpha"], e["objective"]

        def share(entry, alpha=alpha, best=best):
            if not entry or entry.get("W_k") is None:
                return "—"
            return f"{(alpha * entry['W_k'] + (1 - alpha) * entry['W_r']) / best:.6f}"

        cells = [
            share(by_alpha.get(alpha)),
            share(qp.get(alpha)),
            *(share(kinematic.get(x)) for x in (1, 2, 3, 4)),
            share(baselines.get("diffik-constrained")),
            share(baselines.get("diffik")),
        ]
        if reconfigured:
            cells.insert(1, share(reconfigured.get(alpha)))
        bound = e.get("upper_bound")
        cells.append(f"{best / bound:.6f}" if bound else "—")
        lines.append(f"| {alpha:g} | " + " | ".join(cells) + " |")
    return lines + [""]


_SHARE_COLUMNS = (
    "SQP",
    "QP",
    "kinematic exp. 1",
    "exp. 2",
    "exp. 3",
    "exp. 4",
    "diffik-constrained",
    "diffik (leaves the plane)",
)


def report_markdown(
    *,
    cases: dict,
    maps: dict,
    paper: dict,
    quick: bool,
    n_alphas: int,
    timing: dict,
    overrides: dict | None = None,
    sections: Sequence[str] = (),
) -> str:
    """The report's text (see the module docstring); ``sections``: markdown lines of
    further studies, appended at the end."""
    now = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    first = next(iter(cases.values()))["scenario"]
    c = first.controller
    lines = [
        "# The paper's section 7, reproduced",
        "",
        f"Generated by `drake-constrained reproduce{' --quick' if quick else ''}` on {now}: "
        f"{n_alphas} alpha values per method, {timing['computed']} runs computed and "
        f"{timing['reused']} reused in {timing['sweep_s']:.0f} s "
        f"({timing['total_s']:.0f} s in all).",
        "",
        "Settings the paper does not give (ours, the same for both cases): control "
        f"period T = {first.period:g} s, tracking tube delta = {1e3 * c.delta:g} mm per "
        f"axis, |theta_dot| <= {c.velocity_bound:g} rad/s, constraint kind "
        f"`{first.constraint.kind.value}` with drift feedback k_c = "
        f"{first.constraint.gain:g} 1/s, SQP solver {c.solver}, objective scale "
        f"{c.objective_scale:g}, joint-velocity regularisation {c.regularization:g}, kink "
        f"branch {c.kink_branch:+d}, internal loop `{first.internal_loop.kind}`. "
        "See `docs/formulation.md` for each choice.",
        "",
    ]
    if overrides:
        lines += [
            "**Overridden from the command line** (not the sims/ files): "
            + ", ".join(f"`{k}={v}`" for k, v in overrides.items())
            + ". These numbers are not the paper's experiment.",
            "",
        ]
    lines += [
        "## Figures 5 and 6: the index maps",
        "",
        f"- ![Figure 5](fig5_w_k.png) peak of w_k: paper about "
        f"{paper['w_k_peak']:.3e} m^3 (Figure 5, at odd multiples of pi/4); ours "
        f"{maps['w_k_peak']:.4e} m^3 at theta3 = {maps['w_k_peak_theta3']:.3f} rad "
        f"({maps['resolution']} x {maps['resolution']} grid).",
        f"- ![Figure 6](fig6_w_r.png) w_r over theta5 x theta6: {maps['w_r_min']:.3g} .. "
        f"{maps['w_r_max']:.3g} m^3, theta1..4 at theta(0) (with k = 4 < 6, w_r is only "
        "approximately a function of theta5, theta6 alone).",
        "",
    ]
    for name, case in cases.items():
        stem = Path(case["path_figure"]).name
        shown = case["shown"]["label"] if case["shown"] else "none"
        replay = case["replay"]
        replay_text = (
            f"[replay]({name}/replay.html)" if replay["path"] else f"replay: {replay['status']}"
        )
        lines += [
            f"## {case['title']}",
            "",
            f"Figures: [desired path]({name}/{stem}) (with the actual path of "
            f"{shown}), [Pareto front]({name}/pareto.png), "
            f"[comparison of methods]({name}/comparison.md), {replay_text}.",
            "",
            f"![Pareto front]({name}/pareto.png)",
            "",
        ]
        lines += _case_table(case, paper, n_alphas)
        lines += ["", "Where and why they differ:", ""]
        lines += [f"- {note}" for note in _differences(case, paper, n_alphas)]
        lines.append("")
        lines += _optimal_section(case)
    same = [case["summary"]["n_non_dominated"] for case in cases.values()]
    lines += [
        "## Both cases",
        "",
        f"The paper reports the same counts (22/79) for both cases; ours are "
        f"{' and '.join(str(n) for n in same)} non-dominated.",
        "",
    ]
    lines += list(sections)
    return "\n".join(lines)


def write_report(path: Path, **kwargs) -> Path:
    """Write :func:`report_markdown` to ``path`` atomically."""
    from drake_constrained.results import write_text

    return write_text(path, report_markdown(**kwargs))
