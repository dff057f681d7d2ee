"""Dominance flags against a brute-force reading of the definition (eqs. 43-44)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_constrained.errors import ValidationError
from drake_constrained.studies.dominance import dominated_by, dominates, non_dominated


def brute_dominates(a, b) -> bool:
    """a dominates b: >= in both objectives and > in at least one (maximised)."""
    return (a[0] >= b[0] and a[1] >= b[1]) and (a[0] > b[0] or a[1] > b[1])


# Few distinct values, so that ties in one coordinate and exact duplicates are common.
coordinate = st.sampled_from([0.0, 1.0, 2.0, 2.5, 3.0, -1.0])
point = st.tuples(coordinate, coordinate)


@settings(max_examples=300, deadline=None)
@given(st.lists(point, min_size=0, max_size=12))
def test_non_dominated_matches_the_definition(points):
    flags = non_dominated(np.array(points, dtype=float).reshape(-1, 2))
    expected = [
        not any(brute_dominates(q, p) for j, q in enumerate(points) if j != i)
        for i, p in enumerate(points)
    ]
    assert flags.tolist() == expected


@settings(max_examples=200, deadline=None)
@given(st.lists(point, min_size=0, max_size=6), st.lists(point, min_size=0, max_size=10))
def test_dominated_by_matches_the_definition(extra, reference):
    flags = dominated_by(
        np.array(extra, dtype=float).reshape(-1, 2), np.array(reference, dtype=float).reshape(-1, 2)
    )
    expected = [any(brute_dominates(q, p) for q in reference) for p in extra]
    assert flags.tolist() == expected


def test_duplicates_do_not_dominate_each_other():
    points = np.array([[1.0, 1.0], [1.0, 1.0], [0.5, 2.0], [0.5, 1.0]])
    assert non_dominated(points).tolist() == [True, True, True, False]
    # A point equal to a reference point is not dominated by it.
    assert dominated_by([[1.0, 1.0]], [[1.0, 1.0]]).tolist() == [False]
    assert not dominates([1.0, 1.0], [1.0, 1.0])


def test_a_tie_in_one_objective_with_a_gain_in_the_other_dominates():
    assert dominates([1.0, 2.0], [1.0, 1.0])
    assert non_dominated([[1.0, 2.0], [1.0, 1.0]]).tolist() == [True, False]
    assert dominated_by([[1.0, 1.0], [2.0, 0.0]], [[1.0, 2.0]]).tolist() == [True, False]


def test_points_on_a_strict_trade_off_are_all_non_dominated():
    w_k = np.linspace(0.0, 1.0, 11)
    points = np.column_stack([w_k, 1.0 - w_k**2])
    assert non_dominated(points).all()
    # Each point shifted down-left is dominated by its original.
    assert dominated_by(points - 1e-9, points).all()


def test_non_finite_points_are_off_the_front_and_dominate_nothing():
    points = np.array([[np.nan, 5.0], [1.0, 1.0], [np.inf, np.inf]])
    assert non_dominated(points).tolist() == [False, True, False]
    assert dominated_by([[0.5, 0.5]], [[np.nan, np.nan]]).tolist() == [False]
    assert dominated_by([[np.nan, 0.0]], [[1.0, 1.0]]).tolist() == [True]


def test_bad_shapes_are_refused():
    with pytest.raises(ValidationError, match="points"):
        non_dominated(np.zeros((3, 3)))
    with pytest.raises(ValidationError, match="candidates"):
        dominated_by(np.zeros(4), np.zeros((2, 2)))
