"""ID switches, fragmentations and MT / PT / ML of ground-truth trajectories, in one compiled walk.

The script walks each ground-truth trajectory frame by frame keeping `last_id`, the result id of
the last matched frame (an ignored frame resets it to -1 and is skipped). With `g` the matched
result id per frame (-1 = unmatched) and `ign` the ignored flag:
  ID switch at f >= 1 (not ignored): last_id != g[f], last_id != -1, g[f] != -1, g[f-1] != -1;
  fragmentation at 1 <= f < n-1 (not ignored): g[f-1] != g[f], last_id != -1, g[f] != -1, g[f+1] != -1,
  plus one at f = n-1 when g[n-2] != g[n-1], g[n-1] != -1 and it is not ignored;
  tracked frames = (g[0] != -1) + matched non-ignored frames f >= 1; ratio over non-ignored frames:
  > 0.8 mostly tracked, < 0.2 (or never matched) mostly lost, else partly tracked; trajectories
  ignored in every frame are not counted.
Here `last_id` before frame f is the value of its latest "event": frame 0 (value g[0]), ignored
frames (value -1) and matched frames (value g[f]). The evaluation runs these counts once per
recall threshold and class (about a hundred times per metrics message), so they are one compiled
walk over the rows in trajectory order (`_walk`): numpy's dozen calls per pass cost more than
the walk itself, and the running metrics are computed while frames stream through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class TrajectoryCounts:
    id_switches: int
    fragmentations: int
    mostly_tracked: int
    partly_tracked: int
    mostly_lost: int
    counted: int  # trajectories not ignored in every frame


class TrajectoryLayout:
    """The static part: which ground-truth rows form which trajectory, in frame order."""

    def __init__(self, trajectory: np.ndarray, ignored: np.ndarray):
        self.order = np.argsort(trajectory, kind="stable")
        traj = trajectory[self.order]
        n = len(traj)
        self.first = np.ones(n, dtype=bool)
        self.first[1:] = traj[1:] != traj[:-1]
        self.last = np.ones(n, dtype=bool)
        self.last[:-1] = self.first[1:]
        self.starts = np.flatnonzero(self.first)
        self.ignored = ignored[self.order]
        if n:
            self.all_ignored = np.logical_and.reduceat(self.ignored, self.starts)
            self.not_ignored_frames = np.add.reduceat((~self.ignored).astype(np.int64), self.starts)
        else:
            self.all_ignored = np.zeros(0, dtype=bool)
            self.not_ignored_frames = np.zeros(0, dtype=np.int64)

    def counts(self, matched: np.ndarray) -> TrajectoryCounts:
        """`matched`: per ground-truth row (input order), the matched result track (-1 = none)."""
        if len(self.order) == 0:
            return TrajectoryCounts(0, 0, 0, 0, 0, 0)
        switch, fragment, tracked, never = self._walked(matched[self.order])
        counted = ~self.all_ignored
        scored = counted & ~never
        ratio = tracked / np.maximum(self.not_ignored_frames, 1)
        mt = int(np.count_nonzero(scored & (ratio > 0.8)))
        low = int(np.count_nonzero(scored & (ratio < 0.2)))
        ml = low + int(np.count_nonzero(counted & never))
        pt = int(np.count_nonzero(scored)) - mt - low
        return TrajectoryCounts(
            int(np.count_nonzero(switch)), int(np.count_nonzero(fragment)), mt, pt, ml, int(np.count_nonzero(counted))
        )

    def events(self, matched: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per ground-truth row (input order): is it an ID switch, is it a fragmentation (the rows
        `counts` counts)."""
        switch = np.zeros(len(self.order), dtype=bool)
        fragment = np.zeros(len(self.order), dtype=bool)
        if len(self.order):
            switch[self.order], fragment[self.order] = self._walked(matched[self.order])[:2]
        return switch, fragment

    def _walked(self, g: np.ndarray):
        """`_walk` of the rows in trajectory order: (switch, fragment) per row, (tracked, never) per trajectory."""
        n, trajectories = len(g), len(self.starts)
        switch, fragment = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        tracked, never = np.empty(trajectories, dtype=np.int64), np.empty(trajectories, dtype=bool)
        _walk(
            np.ascontiguousarray(g, dtype=np.int64),
            self.first,
            self.last,
            self.ignored,
            switch,
            fragment,
            tracked,
            never,
        )
        return switch, fragment, tracked, never


@njit(cache=True)
def _walk(g, first, last, ignored, switch, fragment, tracked, never):
    """The script's frame-by-frame walk (module docstring) over rows in trajectory order, each
    trajectory's rows in frame order: the ID switch and fragmentation flags of each row, and per
    trajectory the tracked frames and whether it was never matched."""
    t = -1
    last_id = -1
    for i in range(len(g)):
        hit = g[i] != -1
        if first[i]:
            t += 1
            tracked[t] = 0
            never[t] = True
        active = not first[i] and not ignored[i]
        if hit:
            never[t] = False
            if first[i] or active:
                tracked[t] += 1
        switch[i] = False
        fragment[i] = False
        if not first[i]:
            prev = g[i - 1]
            if active and hit and last_id != -1:
                switch[i] = last_id != g[i] and prev != -1
                fragment[i] = prev != g[i] and not last[i] and g[i + 1] != -1
            if last[i] and hit and not ignored[i] and prev != g[i]:
                fragment[i] = True
        if first[i]:
            last_id = g[i]
        elif ignored[i]:
            last_id = -1
        elif hit:
            last_id = g[i]
