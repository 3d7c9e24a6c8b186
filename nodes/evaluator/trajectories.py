"""ID switches, fragmentations and MT / PT / ML of ground-truth trajectories, vectorised.

The script walks each ground-truth trajectory frame by frame keeping `last_id`, the result id of
the last matched frame (an ignored frame resets it to -1 and is skipped). With `g` the matched
result id per frame (-1 = unmatched) and `ign` the ignored flag:
  ID switch at f >= 1 (not ignored): last_id != g[f], last_id != -1, g[f] != -1, g[f-1] != -1;
  fragmentation at 1 <= f < n-1 (not ignored): g[f-1] != g[f], last_id != -1, g[f] != -1, g[f+1] != -1,
  plus one at f = n-1 when g[n-2] != g[n-1], g[n-1] != -1 and it is not ignored;
  tracked frames = (g[0] != -1) + matched non-ignored frames f >= 1; ratio over non-ignored frames:
  > 0.8 mostly tracked, < 0.2 (or never matched) mostly lost, else partly tracked; trajectories
  ignored in every frame are not counted.
Here `last_id` before frame f is a forward fill over "events": frame 0 (value g[0]), ignored
frames (value -1) and matched frames (value g[f]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
        self.positions = np.arange(n)
        if n:
            self.all_ignored = np.logical_and.reduceat(self.ignored, self.starts)
            self.not_ignored_frames = np.add.reduceat((~self.ignored).astype(np.int64), self.starts)
        else:
            self.all_ignored = np.zeros(0, dtype=bool)
            self.not_ignored_frames = np.zeros(0, dtype=np.int64)
        self.active = ~self.first & ~self.ignored

    def counts(self, matched: np.ndarray) -> TrajectoryCounts:
        """`matched`: per ground-truth row (input order), the matched result track (-1 = none)."""
        if len(self.order) == 0:
            return TrajectoryCounts(0, 0, 0, 0, 0, 0)
        g = matched[self.order]
        hit = g != -1
        switch, fragment = self._events(g)
        id_switches = int(np.count_nonzero(switch))
        fragments = int(np.count_nonzero(fragment))
        tracked = np.add.reduceat((hit & (self.first | self.active)).astype(np.int64), self.starts)
        never = np.logical_and.reduceat(~hit, self.starts)
        counted = ~self.all_ignored
        scored = counted & ~never
        ratio = tracked / np.maximum(self.not_ignored_frames, 1)
        mt = int(np.count_nonzero(scored & (ratio > 0.8)))
        ml = int(np.count_nonzero(scored & (ratio < 0.2))) + int(np.count_nonzero(counted & never))
        pt = int(np.count_nonzero(scored)) - mt - int(np.count_nonzero(scored & (ratio < 0.2)))
        return TrajectoryCounts(id_switches, fragments, mt, pt, ml, int(np.count_nonzero(counted)))

    def events(self, matched: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per ground-truth row (input order): is it an ID switch, is it a fragmentation (the rows
        `counts` counts)."""
        switch = np.zeros(len(self.order), dtype=bool)
        fragment = np.zeros(len(self.order), dtype=bool)
        if len(self.order):
            switch[self.order], fragment[self.order] = self._events(matched[self.order])
        return switch, fragment

    def _events(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ID switch and fragmentation flags of the rows in trajectory order (see the module docstring)."""
        hit = g != -1
        event = self.first | self.ignored | hit
        value = np.where(self.first, g, np.where(self.ignored, -1, g))
        last_event = np.maximum.accumulate(np.where(event, self.positions, 0))
        last_id = np.empty_like(g)
        last_id[0] = -1
        last_id[1:] = value[last_event[:-1]]
        prev = np.roll(g, 1)
        nxt = np.roll(g, -1)
        base = self.active & hit & (last_id != -1)
        switch = base & (last_id != g) & (prev != -1)
        fragment = base & (prev != g) & ~self.last & (nxt != -1)
        fragment |= self.last & ~self.first & hit & ~self.ignored & (prev != g)
        return switch, fragment
