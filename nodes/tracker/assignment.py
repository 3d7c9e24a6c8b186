"""The minimum-cost assignment of the tracker's association, compiled.

Why not call scipy: `scipy.optimize.linear_sum_assignment` is the right algorithm, but as a call
out of compiled code it costs the tracker's per-frame step a round trip through Python and numpy
(about 80 us of a frame's 280 us per class when the caches are cold, at 10 Hz), and importing
`scipy.optimize` costs every tracker process 0.4 s. This is the same algorithm, the shortest
augmenting path method of Crouse ("On implementing 2D rectangular assignment algorithms", IEEE
TAES 52(4), 2016), with the same arithmetic order and tie rules as scipy's implementation (columns
scanned from the last, a tie won by a column not yet assigned), so a matrix gets the same
assignment: tests/test_tracker_assignment.py checks it against scipy on random and tied matrices,
and the reference mode's byte-for-byte reproduction of AB3DMOT (which uses scipy) rests on it.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _shortest_path(cost, u, v, path, row4col, shortest, row, visited_rows, visited_cols, remaining):
    """Grow a shortest augmenting path from `row` over the reduced costs; return its free end
    column and the path's length (-1 when no finite path exists)."""
    nc = cost.shape[1]
    for it in range(nc):
        remaining[it] = nc - it - 1
    visited_rows[:] = False
    visited_cols[:] = False
    shortest[:] = np.inf
    n_remaining = nc
    min_val = 0.0
    i = row
    while True:
        best, lowest = -1, np.inf
        visited_rows[i] = True
        for it in range(n_remaining):
            j = remaining[it]
            r = min_val + cost[i, j] - u[i] - v[j]
            if r < shortest[j]:
                path[j] = i
                shortest[j] = r
            if shortest[j] < lowest or (shortest[j] == lowest and row4col[j] == -1):
                lowest = shortest[j]
                best = it
        min_val = lowest
        if min_val == np.inf:
            return -1, min_val
        j = remaining[best]
        visited_cols[j] = True
        n_remaining -= 1
        remaining[best] = remaining[n_remaining]
        if row4col[j] == -1:
            return j, min_val
        i = row4col[j]


@njit(cache=True)
def min_cost_assignment(cost):
    """Rows and columns (ascending rows) of a minimum-cost assignment of an (n, m) matrix of finite
    costs: every row assigned when n <= m, else every column. Raises ValueError for a non-finite
    cost."""
    n, m = cost.shape
    if n == 0 or m == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    for value in cost.ravel():
        if not np.isfinite(value):
            raise ValueError("the cost matrix holds a NaN or infinite entry")
    transposed = m < n
    c = np.ascontiguousarray(cost.T) if transposed else np.ascontiguousarray(cost)
    nr, nc = c.shape
    u, v = np.zeros(nr), np.zeros(nc)
    shortest = np.empty(nc)
    path = np.full(nc, -1, np.int64)
    col4row = np.full(nr, -1, np.int64)
    row4col = np.full(nc, -1, np.int64)
    visited_rows, visited_cols = np.zeros(nr, np.bool_), np.zeros(nc, np.bool_)
    remaining = np.empty(nc, np.int64)
    for row in range(nr):
        sink, min_val = _shortest_path(c, u, v, path, row4col, shortest, row, visited_rows, visited_cols, remaining)
        u[row] += min_val  # the dual variables
        for i in range(nr):
            if visited_rows[i] and i != row:
                u[i] += min_val - shortest[col4row[i]]
        for j in range(nc):
            if visited_cols[j]:
                v[j] -= min_val - shortest[j]
        j = sink  # augment along the path
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == row:
                break
    if not transposed:
        return np.arange(nr), col4row
    order = np.argsort(col4row)
    return col4row[order], order
