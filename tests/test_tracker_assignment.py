"""The tracker's compiled minimum-cost assignment equals scipy's linear_sum_assignment, the one
AB3DMOT uses: same rows and columns, ties included (nodes/tracker/assignment.py)."""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from nodes.tracker.assignment import min_cost_assignment


def test_a_hand_checked_assignment():
    # the optimum picks 1 + 2 + 2 = 5 (row 0 -> column 1, row 1 -> column 0, row 2 -> column 2)
    rows, cols = min_cost_assignment(np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]]))
    assert rows.tolist() == [0, 1, 2] and cols.tolist() == [1, 0, 2]


def test_wide_and_tall_matrices_assign_every_row_or_every_column():
    wide = np.array([[5.0, 1.0, 9.0, 0.5]])
    assert [a.tolist() for a in min_cost_assignment(wide)] == [[0], [3]]
    tall = wide.T.copy()
    assert [a.tolist() for a in min_cost_assignment(tall)] == [[3], [0]]
    assert [a.tolist() for a in min_cost_assignment(np.zeros((0, 3)))] == [[], []]


@pytest.mark.parametrize(
    "kind",
    ["normal", "ties", "gated", "float32"],
)
def test_equal_to_scipy(kind):
    rng = np.random.default_rng(7)
    for _ in range(3000):
        n, m = rng.integers(1, 12, size=2)
        if kind == "normal":
            cost = rng.normal(size=(n, m))
        elif kind == "ties":  # small integers: many optimal assignments, the tie rules decide
            cost = rng.integers(0, 3, size=(n, m)).astype(float)
        elif kind == "gated":  # the default mode's forbidden pairs
            cost = np.where(rng.random((n, m)) < 0.6, 1e6, -rng.random((n, m)))
        else:  # the reference mode's float32 affinities
            cost = -rng.random((n, m)).astype(np.float32)
        expected = linear_sum_assignment(cost)
        got = min_cost_assignment(cost)
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1]), cost


def test_a_non_finite_cost_is_refused():
    with pytest.raises(ValueError, match="NaN or infinite"):
        min_cost_assignment(np.array([[1.0, np.inf], [0.0, 2.0]]))
