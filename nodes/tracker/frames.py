"""Between the bus's (or a data set's) one-table frames and the core's per-category frames.

A frame of detections arrives as one table of every class (`mot3d.detections`, or a data set's
`DetectionFrame`: boxes, scores, classes, alpha, bbox2d); the core tracks each category on its
own (`FrameDetections`), carrying per detection an opaque `extras` row to the track it updates
(here: alpha and the 2D box, which the KITTI result rows repeat from the last detection). This
module is the one place that splits a frame by class and packs the extras, and the one place that
merges the categories' `TrackSet`s back into a `mot3d.tracks` message (categories in the
configured order, as `mot3d track` writes them)."""

from __future__ import annotations

import bisect

import numpy as np

from nodes.tracker.core import FrameDetections, TrackSet
from pipeline import codecs

EXTRA_DIM = 5  # alpha, x1, y1, x2, y2


def split_by_class(dets, categories: list[str]) -> dict[str, FrameDetections]:
    """Per category, the rows of `dets` of that class (in their order). Missing alpha / bbox2d
    are carried as zeros; `kitti_ry` (the KITTI headings as written, which the reference mode
    filters) when the frame has it. Rows are grouped by category with a stable sort (none when
    they come grouped already, as a data set's replay sends them), and each category gets
    contiguous slices of them: a few numpy calls per frame, not per category."""
    classes = dets.classes
    n = len(classes)
    other = len(categories)  # other classes sort last
    keys = [categories.index(c) if c in categories else other for c in classes]
    extras = np.empty((n, EXTRA_DIM))
    extras[:, 0] = 0.0 if dets.alpha is None else dets.alpha
    extras[:, 1:] = 0.0 if dets.bbox2d is None else dets.bbox2d
    kitti_ry = getattr(dets, "kitti_ry", None)
    kitti_ry = None if kitti_ry is None else np.array(kitti_ry, float)
    if any(a > b for a, b in zip(keys, keys[1:])):
        order = np.argsort(keys, kind="stable")
        boxes, scores, extras = dets.boxes[order], dets.scores[order], extras[order]
        kitti_ry = None if kitti_ry is None else kitti_ry[order]
        keys.sort()
    else:  # copies all the same: a message's arrays are read-only views of its payload
        boxes, scores = np.array(dets.boxes, float), np.array(dets.scores, float)
    out, start = {}, 0
    for k, category in enumerate(categories):
        end = bisect.bisect_right(keys, k, start)
        ry = None if kitti_ry is None else kitti_ry[start:end]
        out[category] = FrameDetections(boxes[start:end], scores[start:end], extras[start:end], ry)
        start = end
    return out


def tracks_message(header: codecs.Header, outputs: dict[str, TrackSet], categories: list[str]) -> codecs.Tracks:
    """One frame's tracks of every category as a mot3d.tracks message."""
    sets = [outputs[c] for c in categories]
    extras = np.concatenate([s.extras for s in sets])
    with_ry = all(s.kitti_ry is not None for s in sets)
    return codecs.Tracks(
        header=header,
        ids=np.concatenate([s.ids for s in sets]),
        boxes=np.concatenate([s.boxes for s in sets]),
        velocities=np.concatenate([s.velocities for s in sets]),
        scores=np.concatenate([s.scores for s in sets]),
        classes=[c for c, s in zip(categories, sets) for _ in range(len(s))],
        hits=np.concatenate([s.hits for s in sets]),
        time_since_update=np.concatenate([s.time_since_update for s in sets]),
        alpha=extras[:, 0],
        bbox2d=extras[:, 1:5],
        kitti_ry=np.concatenate([s.kitti_ry for s in sets]) if with_ry else None,
    )
