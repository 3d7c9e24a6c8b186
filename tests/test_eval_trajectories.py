"""The compiled trajectory walk agrees with a plain frame-by-frame walk of each trajectory (the documented rules)."""

from __future__ import annotations

import numpy as np

from nodes.evaluator.trajectories import TrajectoryLayout


def walk(g: list[int], ign: list[bool]) -> tuple[int, int, str | None]:
    """(id switches, fragmentations, "MT"/"PT"/"ML"/None) of one trajectory, frame by frame."""
    if all(ign):
        return 0, 0, None
    if all(x == -1 for x in g):
        return 0, 0, "ML"
    ids = frag = 0
    last_id = g[0]
    tracked = 1 if g[0] >= 0 else 0
    f = 0
    for f in range(1, len(g)):
        if ign[f]:
            last_id = -1
            continue
        if last_id != g[f] and last_id != -1 and g[f] != -1 and g[f - 1] != -1:
            ids += 1
        if f < len(g) - 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and g[f + 1] != -1:
            frag += 1
        if g[f] != -1:
            tracked += 1
            last_id = g[f]
    if len(g) > 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and not ign[f]:
        frag += 1
    ratio = tracked / float(len(g) - sum(ign))
    return ids, frag, "MT" if ratio > 0.8 else "ML" if ratio < 0.2 else "PT"


def test_matches_frame_by_frame_walk_on_random_trajectories():
    rng = np.random.default_rng(7)
    for _ in range(200):
        n_traj = int(rng.integers(1, 6))
        lengths = rng.integers(1, 12, size=n_traj)
        traj = np.repeat(np.arange(n_traj), lengths)
        perm = rng.permutation(len(traj))  # rows of the trajectories interleave; each keeps its frame order
        rows_traj = np.empty(len(traj), dtype=np.int64)
        rows_traj[perm] = traj
        matched = np.where(rng.random(len(traj)) < 0.3, -1, rng.integers(0, 3, size=len(traj)))
        ignored = rng.random(len(traj)) < 0.2
        layout = TrajectoryLayout(rows_traj, ignored)
        got = layout.counts(matched)
        want_ids = want_frag = 0
        classes = []
        for t in range(n_traj):
            rows = np.flatnonzero(rows_traj == t)  # input order = frame order within the trajectory
            ids, frag, cls = walk(matched[rows].tolist(), ignored[rows].tolist())
            want_ids, want_frag = want_ids + ids, want_frag + frag
            classes.append(cls)
        assert got.id_switches == want_ids
        assert got.fragmentations == want_frag
        assert (got.mostly_tracked, got.partly_tracked, got.mostly_lost) == (
            classes.count("MT"),
            classes.count("PT"),
            classes.count("ML"),
        )
        assert got.counted == sum(c is not None for c in classes)


def test_worked_example():
    # one trajectory: matched ids 5 5 -1 6 6 with frame 2 unmatched: a switch at f=3 needs g[2] matched,
    # so no switch; fragmentation at f=3 (g[2] != g[3], last_id 5, g[4] matched)
    layout = TrajectoryLayout(np.zeros(5, dtype=np.int64), np.zeros(5, dtype=bool))
    c = layout.counts(np.array([5, 5, -1, 6, 6]))
    assert (c.id_switches, c.fragmentations, c.mostly_tracked, c.partly_tracked) == (0, 1, 0, 1)
    c = layout.counts(np.array([5, 5, 6, 6, 6]))
    assert (c.id_switches, c.fragmentations, c.mostly_tracked) == (1, 1, 1)
