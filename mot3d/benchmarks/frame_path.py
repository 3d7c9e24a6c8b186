"""The host's phase, as `mot3d bench pipeline` prints it first: the tracker's frame path in the
bench's own process, hot, with no bus.

This machine's host moves every figure of the bench by a fifth between consecutive commands and by
up to half between sessions (docs/latency.md), and a pipeline figure alone cannot say whether a
change or the host moved it. This one can: a detections message decoded, its three classes
tracked in the node's one compiled call (`frames.track_frame`) and the tracks encoded, frame
after frame of one sequence, with no other process, no hub and no idle time between frames. The
sequence is tracked twice on fresh trackers; the second pass is timed, so code and data are warm
(the first loads the compiled kernels).
"""

from __future__ import annotations

import time

import numpy as np

from nodes.tracker import frames
from nodes.tracker.core import StreamTracker, TrackerConfig
from pipeline import codecs
from pipeline.formats.dataset import KittiLayout, read_detection_frames

CATEGORIES = ("Car", "Pedestrian", "Cyclist")
DETECTOR = "pointrcnn"


def frame_path_us(layout: KittiLayout, seq: str) -> np.ndarray:
    """Per frame of `seq`, the microseconds of its decode, tracking and encode, in the second of
    two passes."""
    configs = [TrackerConfig.for_category(c) for c in CATEGORIES]
    payloads = [
        codecs.encode(
            codecs.Detections(
                codecs.Header(codecs.Detections.SCHEMA, codecs.Detections.VERSION, seq, f, 1, f, DETECTOR, "ego"),
                **vars(d),  # a DetectionFrame's fields are the message's
            )
        )
        for f, d in enumerate(read_detection_frames(layout, seq, DETECTOR, list(CATEGORIES), layout.count_frames(seq)))
    ]
    for _ in range(2):
        tracker = StreamTracker(configs, extra_dim=frames.EXTRA_DIM)
        took = []
        for f, payload in enumerate(payloads):
            start = time.perf_counter_ns()
            detections = codecs.decode(codecs.Detections, payload)
            header = codecs.Header(codecs.Tracks.SCHEMA, codecs.Tracks.VERSION, seq, f, 1, f, "tracker", "ego")
            tracks, _ = frames.track_frame(tracker, detections, header)
            codecs.encode(tracks)
            took.append(time.perf_counter_ns() - start)
    return np.array(took) / 1e3


def line(layout: KittiLayout, seq: str) -> str:
    took = frame_path_us(layout, seq)
    return (
        f"host reference: the tracker's frame in this process, hot, no bus (decode, {len(CATEGORIES)} classes, "
        f"encode): median {np.median(took):.0f} us over {seq}'s {len(took)} frames "
        "(it moves with the host's phase, as every figure below does: compare commands by it)"
    )
