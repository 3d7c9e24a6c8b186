"""Track mean scores and the recall-threshold grid of the integral metrics (sAMOTA, AMOTA, AMOTP)."""

from __future__ import annotations

import math
from functools import reduce
from itertools import repeat
from operator import add

import numpy as np


def _sequential_sum(values) -> float:
    """Left-to-right float sum, as Python's built-in sum() does before 3.12 (which produced the reference)."""
    return reduce(add, values, 0.0)


class TrackMeans:
    """The mean score of every track, pass after pass.

    The script overwrites every box's score with its track's mean at the start of each pass, so
    pass k averages the n copies of pass k-1's mean; adding a number to itself n times in floating
    point can drift by a unit in the last place, which can move a track across a threshold equal to
    its own earlier mean. `reaverage=True` reproduces that; otherwise the first mean is kept."""

    def __init__(self, track_scores: list[list[float]], reaverage: bool):
        self._counts = [len(s) for s in track_scores]
        if reaverage:
            self._means = [_sequential_sum(s) / float(len(s)) for s in track_scores]
        else:
            self._means = [math.fsum(s) / len(s) for s in track_scores]
        self._unsettled = list(range(len(track_scores))) if reaverage else []
        self._current = np.array(self._means, dtype=float)

    def current(self) -> np.ndarray:
        """The means the latest pass used."""
        return self._current

    def next_pass(self) -> np.ndarray:
        """The means of the next pass."""
        if not self._unsettled:
            return self._current
        means, counts = self._means, self._counts
        still = []
        for t in self._unsettled:
            x = means[t]
            y = _sequential_sum(repeat(x, counts[t])) / float(counts[t])
            if y != x:
                means[t] = y
                still.append(t)
        self._unsettled = still
        self._current = np.array(means, dtype=float)
        return self._current


def recall_thresholds(
    tp_scores: np.ndarray, num_gt: int, points: int, accumulated: bool
) -> tuple[list[float], list[float]]:
    """Score thresholds for the recall targets 1/points ... 1 (those reached), and the targets.

    TP scores sorted descending; for each target in turn, take the first score whose recall
    (i+1)/num_gt is at least as close to the target as the next one's would be. `accumulated`:
    targets built by adding 1/points repeatedly, as the script does (else exact k/points)."""
    scores = np.sort(np.asarray(tp_scores, dtype=float))[::-1].tolist()
    n = len(scores)
    thresholds, recalls = [], []
    step = 1 / float(points)
    target, k = 0.0, 0
    for i, score in enumerate(scores):
        l_recall = (i + 1) / float(num_gt)
        r_recall = (i + 2) / float(num_gt) if i < n - 1 else l_recall
        if (r_recall - target) < (target - l_recall) and i < n - 1:
            continue
        thresholds.append(score)
        recalls.append(target)
        k += 1
        target = target + step if accumulated else k / float(points)
    return thresholds[1:], recalls[1:]
