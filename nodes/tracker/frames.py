"""Between the bus's (or a data set's) frames of every class and the core's tables.

A frame of detections arrives as one table of every class (`mot3d.detections`, or a data set's
`DetectionFrame`: boxes, scores, classes, alpha, bbox2d); the core tracks each category on its
own (`FrameDetections`), carrying per detection an opaque `extras` row to the track it updates
(here: alpha and the 2D box, which the KITTI result rows repeat from the last detection). This
module is the one place that packs a frame's extras and classes for the core
(`detection_rows`) and the one place that turns the core's tracks of every category into a
`mot3d.tracks` message (categories in the configured order, as `mot3d track` writes them)."""

from __future__ import annotations

import numpy as np

from nodes.tracker.core import FrameDetections, StreamTracker, TrackSet, group_by_category
from pipeline import codecs

EXTRA_DIM = 5  # alpha, x1, y1, x2, y2


def detection_rows(dets, categories: list[str]) -> tuple[FrameDetections, np.ndarray, int]:
    """The frame's detections as one table for the core, with alpha and the 2D box packed as
    each row's extras (zeros when missing) and `kitti_ry` (the KITTI headings as written, which
    the reference mode filters) when the frame has it; each row's index in `categories`
    (len(categories) for the other classes); and how many rows are of the other classes."""
    other = len(categories)
    keys = [categories.index(c) if c in categories else other for c in dets.classes]
    extras = np.empty((len(keys), EXTRA_DIM))
    extras[:, 0] = 0.0 if dets.alpha is None else dets.alpha
    extras[:, 1:] = 0.0 if dets.bbox2d is None else dets.bbox2d
    rows = FrameDetections(dets.boxes, dets.scores, extras, getattr(dets, "kitti_ry", None))
    return rows, np.array(keys, np.int64), keys.count(other)


def split_by_class(dets, categories: list[str]) -> dict[str, FrameDetections]:
    """Per category, the rows of `dets` of that class (in their order), as `detection_rows`
    packs them."""
    rows, category, _ = detection_rows(dets, categories)
    return dict(zip(categories, group_by_category(rows, category, len(categories))))


def track_frame(
    tracker: StreamTracker, dets, header: codecs.Header, ego_pose: np.ndarray | None = None
) -> tuple[codecs.Tracks, int]:
    """One frame of a stream tracked (`StreamTracker.update_rows`): its tracks of every category
    as a mot3d.tracks message with `header`, and how many detections were of no tracked class."""
    rows, category, ignored = detection_rows(dets, tracker.categories)
    tracks, track_category = tracker.update_rows(rows, category, ego_pose)
    return tracks_message(header, tracks, track_category, tracker.categories), ignored


def tracks_message(
    header: codecs.Header, tracks: TrackSet, category: np.ndarray, categories: list[str]
) -> codecs.Tracks:
    """One frame's tracks of every category (`category`: each row's index in `categories`) as a
    mot3d.tracks message."""
    return codecs.Tracks(
        header=header,
        ids=tracks.ids,
        boxes=tracks.boxes,
        velocities=tracks.velocities,
        scores=tracks.scores,
        classes=[categories[k] for k in category.tolist()],
        hits=tracks.hits,
        time_since_update=tracks.time_since_update,
        alpha=tracks.extras[:, 0],
        bbox2d=tracks.extras[:, 1:5],
        kitti_ry=tracks.kitti_ry,
    )
