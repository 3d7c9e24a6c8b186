"""Optimal ground-truth / result assignment per frame, solved once per distinct set of kept results.

The script solves, in every frame and every evaluation pass, a minimum-cost assignment on the
gated cost matrix (cost 1 - IoU, forbidden pairs 1e9). Its optimum maximises the number of allowed
pairs first, then minimises their cost, so it splits into the connected components of the graph of
allowed pairs. Most components are one ground truth and one result (matched iff the result is
kept); the others are solved with scipy's linear_sum_assignment on their gated sub-matrix, and the
solution is cached by the set of the component's results that a pass keeps. A score threshold
only changes the components that contain a track it removes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FORBIDDEN = 1e9  # the script's cost for a pair below the IoU threshold


@dataclass
class Component:
    """Ground truth and results of one frame connected by allowed pairs (global row indices)."""

    gt: np.ndarray  # (g,)
    results: np.ndarray  # (r,)
    cost: np.ndarray  # (g, r) gated cost matrix


@dataclass
class PairGraph:
    """The allowed pairs of all frames added so far: single-pair components as arrays, others as Components."""

    single_gt: list = field(default_factory=list)
    single_result: list = field(default_factory=list)
    single_cost: list = field(default_factory=list)
    components: list = field(default_factory=list)

    def add(self, gt: np.ndarray, result: np.ndarray, cost: np.ndarray, gt_offset: int, result_offset: int) -> None:
        """Add the allowed pairs (local row indices within one batch of whole frames)."""
        if len(gt) == 0:
            return
        single = _single_pairs(gt, result)
        self.single_gt.append(gt[single] + gt_offset)
        self.single_result.append(result[single] + result_offset)
        self.single_cost.append(cost[single])
        self.components.extend(_components(gt[~single] + gt_offset, result[~single] + result_offset, cost[~single]))


def _single_pairs(gt: np.ndarray, result: np.ndarray) -> np.ndarray:
    deg_gt = np.bincount(gt)
    deg_result = np.bincount(result)
    return (deg_gt[gt] == 1) & (deg_result[result] == 1)


def _components(gt: np.ndarray, result: np.ndarray, cost: np.ndarray) -> list[Component]:
    if len(gt) == 0:
        return []
    # connected components by label propagation on the (small, per-frame) pair graph
    gt_nodes, gt_local = np.unique(gt, return_inverse=True)
    result_nodes, result_local = np.unique(result, return_inverse=True)
    u, v = gt_local, result_local + len(gt_nodes)
    label = np.arange(len(gt_nodes) + len(result_nodes))
    while True:
        m = np.minimum(label[u], label[v])
        new = label.copy()
        np.minimum.at(new, u, m)
        np.minimum.at(new, v, m)
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    edge_label = label[u]
    out = []
    for lab in np.unique(edge_label):
        e = edge_label == lab
        rows, row_index = np.unique(gt[e], return_inverse=True)
        cols, col_index = np.unique(result[e], return_inverse=True)
        matrix = np.full((len(rows), len(cols)), FORBIDDEN)
        matrix[row_index, col_index] = cost[e]
        out.append(Component(rows, cols, matrix))
    return out


class Matcher:
    """Assignment of one evaluation pass after another, re-solving only what a new kept set changes.

    `cache` maps (component index, kept mask bytes) -> solution and may outlive the Matcher."""

    def __init__(self, graph: PairGraph, n_gt: int, cache: dict):
        from scipy.optimize import linear_sum_assignment

        self._lsa = linear_sum_assignment
        self.single_gt = concat_chunks(graph.single_gt, np.int64)
        self.single_result = concat_chunks(graph.single_result, np.int64)
        self.single_cost = concat_chunks(graph.single_cost, float)
        self.components = graph.components
        sizes = np.array([len(c.results) for c in self.components], dtype=np.int64)
        self.node_result = concat_chunks([c.results for c in self.components], np.int64)
        self.node_component = np.repeat(np.arange(len(sizes)), sizes)
        self.node_start = np.cumsum(sizes) - sizes
        self.cache = cache
        self._kept_nodes = np.zeros(len(self.node_result), dtype=bool)
        self._multi_match = np.full(n_gt, -1, dtype=np.int64)
        self._multi_cost = np.zeros(n_gt)

    def match(self, kept: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per ground-truth row: the matched result row (-1 if none) and its cost, given kept results."""
        kept_nodes = kept[self.node_result]
        for c in np.unique(self.node_component[kept_nodes != self._kept_nodes]).tolist():
            comp = self.components[c]
            start = self.node_start[c]
            mask = kept_nodes[start : start + len(comp.results)]
            key = (c, mask.tobytes())
            solution = self.cache.get(key)
            if solution is None:
                solution = self.cache[key] = self._solve(comp, mask)
            self._multi_match[comp.gt] = -1
            rows, results, costs = solution
            self._multi_match[rows] = results
            self._multi_cost[rows] = costs
        self._kept_nodes = kept_nodes
        match = self._multi_match.copy()
        cost = self._multi_cost.copy()
        on = kept[self.single_result]
        match[self.single_gt] = np.where(on, self.single_result, -1)
        cost[self.single_gt] = self.single_cost
        return match, cost

    def _solve(self, comp: Component, mask: np.ndarray):
        cols = np.flatnonzero(mask)
        if len(cols) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        sub = comp.cost[:, cols]
        r, c = self._lsa(sub)
        allowed = sub[r, c] < FORBIDDEN
        r, c = r[allowed], c[allowed]
        return comp.gt[r], comp.results[cols[c]], sub[r, c]


def concat_chunks(chunks: list, dtype) -> np.ndarray:
    """One array of the concatenated chunks (an empty one of `dtype` when there are none)."""
    return np.concatenate(chunks).astype(dtype, copy=False) if chunks else np.zeros(0, dtype=dtype)
