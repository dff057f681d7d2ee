"""The global search's screening: a start ranked by its family's ridge, arrived or not.

A start screened up to its arrival (studies/search_starts.evaluate_start with
``screen``) is credited with its family's ridge from its last knot on. Where that
knot is far from the ridge the figure is optimistic (docs/reconfigure.md's case II
behind the servo: a start stalled 3.43 rad from its ridge estimated +3.2 % over
staying), so the outcome says whether it arrived, and how far it stalled. It is
ranked by the figure all the same (``choose_full``): the whole start's own J is
what counts, and case I's kinematic ``family-1``, the global optimum's, stalls
0.3 rad short of its ridge before its greedy climb gets there (refusing it lost
the +13 %). Planted here: a start that stalls 1 rad from a ridge and one that ends
0.05 rad from it (the estimate checked against the trapezoid in closed form: a
constant prefix and a constant ridge, g from Drake's kinematics by the numpy
indices).
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.horizon import starts
from drake_constrained.horizon.families import Family
from drake_constrained.laws.reconfigure import ARRIVAL_DISTANCE
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram
from drake_constrained.studies import search_starts
from drake_constrained.systems.controllers import reconfigure_plan as planning

#: The planted start stalls at this knot (0.5 s at T = 10 ms), the task has N knots.
STALL_KNOT, N = 50, 200
RIDGE_G = 0.05  # g on the planted ridge [m^3], constant


@pytest.fixture(scope="module")
def task():
    overrides = {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}
    overrides["controller.reconfigure"] = "auto"
    c = build_diagram(load_scenario("case1", overrides)).wiring.controller
    return planning.horizon_task(c.reconfigure_problem, c.path_preview, 0.0, c.problem.q0, N)


def planted(task, offset: float) -> tuple[np.ndarray, Family]:
    """A start that stays at q0 up to STALL_KNOT and a family whose ridge is q0 moved
    by ``offset`` [rad] on joint 2 (s1), g = RIDGE_G on it."""
    q0 = task.q0
    prefix = np.repeat(q0[None, :], STALL_KNOT + 1, axis=0)
    knots = np.arange(0, N + 1, 10)
    ridge = np.repeat((q0 + offset * np.eye(q0.size)[1])[None, :], knots.size, axis=0)
    family = Family("family-x", knots, ridge, np.full(knots.size, RIDGE_G), 0.0, [])
    return prefix, family


def screened(task, prefix, family, monkeypatch):
    monkeypatch.setattr(starts, "reconfiguring_start", lambda *args, **kwargs: prefix)
    return search_starts.evaluate_start(task, prefix, family, starts.Plan(), screen=True)


def test_a_start_stalled_away_from_its_ridge_is_marked_and_its_figure_kept(task, monkeypatch):
    prefix, family = planted(task, 1.0)
    outcome = screened(task, prefix, family, monkeypatch)
    assert outcome.objective is None and outcome.error is None
    assert outcome.arrived is False
    assert outcome.arrival_distance == pytest.approx(1.0, abs=1e-12)
    assert "not arrived" in outcome.note and "0.5 s" in outcome.note
    # The figure credits the ridge it did not reach: the same trapezoid as arrived.
    assert outcome.estimate == pytest.approx(closed_form(task), rel=1e-9)


def closed_form(task) -> float:
    """The trapezoid of a planted start: g(q0) over [0, M T], the ridge's g over
    [M T, N T]."""
    indices = evaluate_indices(task.problem.kinematics.at(task.q0), task.problem.constraint)
    a_k, a_r = task.weights
    g0 = a_k * indices.w_k + a_r * indices.w_r
    T = task.period
    return g0 * STALL_KNOT * T + RIDGE_G * (N - STALL_KNOT) * T


def test_a_start_that_arrived_is_scored_by_its_ridge(task, monkeypatch):
    prefix, family = planted(task, 0.05)
    outcome = screened(task, prefix, family, monkeypatch)
    assert outcome.error is None and outcome.note is None and outcome.arrived is True
    assert outcome.arrival_distance == pytest.approx(0.05, abs=1e-12)
    assert outcome.arrival_distance < ARRIVAL_DISTANCE
    assert outcome.estimate == pytest.approx(closed_form(task), rel=1e-9)


def test_whole_starts_go_to_the_best_figures_arrived_or_not():
    def outcome(label, estimate, arrived):
        return search_starts.StartOutcome(label, "p", None, 0.0, estimate=estimate, arrived=arrived)

    families = [
        Family(f"family-{i}", np.arange(2), np.zeros((2, 7)), np.zeros(2), 0.0, [])
        for i in range(4)
    ]
    pairs = [(f, starts.Plan()) for f in families]
    screened = [
        outcome("family-0", 1.63, True),
        outcome("family-1", 1.90, False),  # short of its ridge, the best figure
        outcome("family-2", None, None),  # failed: no figure
        outcome("family-3", 1.70, True),
    ]
    chosen = search_starts.choose_full(pairs, screened, 2)
    assert [f.label for f, _ in chosen] == ["family-1", "family-3"]


def test_the_distance_counts_only_the_joints_that_move_anything(task):
    prefix, family = planted(task, 1.0)
    active = np.ones(task.q0.size, bool)
    active[1] = False  # the joint that is off the ridge moves nothing here
    quiet = Family(family.label, family.knots, family.ridge, family.values, 0.0, [], active)
    estimate, distance, arrived = starts.screening_estimate(task, prefix, quiet)
    assert distance == 0.0 and arrived and estimate == starts.estimate_start(task, prefix, quiet)


def test_the_ridges_from_one_knot_are_estimate_start_s_numbers(task):
    # starts.estimates_from (g at theta once, then each ridge): staying's and every
    # ceiling of the controller's decision, the numbers of estimate_start per family.
    families = [planted(task, offset)[1] for offset in (0.0, 0.05, 1.0)]
    lost = Family("lost", families[0].knots, families[0].ridge, np.full(21, np.nan), 0.0, [])
    families.append(lost)
    expected = [starts.estimate_start(task, task.q0[None, :], f) for f in families]
    assert starts.estimates_from(task, task.q0, families) == expected
