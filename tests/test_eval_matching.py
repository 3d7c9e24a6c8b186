"""Component-wise, cached assignment = one optimal assignment of each frame's whole gated matrix."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from nodes.evaluator.matching import FORBIDDEN, Matcher, PairGraph


def _frame_assignment(cost: np.ndarray, kept: np.ndarray) -> dict[int, int]:
    """The script's way: assignment on the frame's gated matrix of kept results; forbidden pairs dropped."""
    cols = np.flatnonzero(kept)
    if cost.shape[0] == 0 or len(cols) == 0:
        return {}
    sub = cost[:, cols]
    rows, c = linear_sum_assignment(sub)
    return {int(r): int(cols[k]) for r, k in zip(rows, c) if sub[r, k] < FORBIDDEN}


def test_components_and_cache_reproduce_whole_frame_assignment():
    rng = np.random.default_rng(3)
    frames = []
    graph = PairGraph()
    n_gt = n_res = 0
    for _ in range(60):
        g, r = int(rng.integers(0, 6)), int(rng.integers(0, 7))
        cost = np.where(rng.random((g, r)) < 0.35, rng.random((g, r)) * 0.75, FORBIDDEN)
        rows, cols = np.nonzero(cost < FORBIDDEN)
        graph.add(rows, cols, cost[rows, cols], n_gt, n_res)
        frames.append((n_gt, n_res, cost))
        n_gt, n_res = n_gt + g, n_res + r
    matcher = Matcher(graph, n_gt, cache={})
    assert len(graph.components) > 5  # the random frames do contain ambiguous components
    for _ in range(25):  # passes with different kept sets, re-using cached component solutions
        kept = rng.random(n_res) < rng.uniform(0.3, 1.0)
        match, cost = matcher.match(kept)
        for g0, r0, frame_cost in frames:
            want = _frame_assignment(frame_cost, kept[r0 : r0 + frame_cost.shape[1]])
            got = {i: int(match[g0 + i] - r0) for i in range(frame_cost.shape[0]) if match[g0 + i] >= 0}
            assert got == want  # random continuous costs: the optimum is unique
            for i, j in got.items():
                assert cost[g0 + i] == frame_cost[i, j]
