"""The host's phase, as `mot3d bench pipeline` prints it first: the tracker's frame path in the
bench's own process, hot, with no bus.

This machine's host moves every figure of the bench by a fifth between consecutive commands and by
up to half between sessions (docs/latency.md), and a pipeline figure alone cannot say whether a
change or the host moved it. This one can: a detections message decoded, its three classes
tracked in the node's one compiled call (`frames.track_frame`) and the tracks encoded, frame
after frame of one sequence, with no other process, no hub and no idle time between frames. The
sequence is tracked PASSES + 1 times on fresh trackers; the first pass loads the compiled kernels
and warms code and data, the others are timed: the reference is the median of their medians, and
their range says how much the host moved during them. The bench prints it before its runs and
again after them, so a drift of the host within one command shows too.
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


PASSES = 5  # timed passes over the sequence (its 154 frames took 25 ms a pass here)


def reference_payloads(layout: KittiLayout, seq: str) -> list[bytes]:
    """The detections messages of `seq`, encoded once for every `line` of a command."""
    return [
        codecs.encode(
            codecs.Detections(
                codecs.Header(codecs.Detections.SCHEMA, codecs.Detections.VERSION, seq, f, 1, f, DETECTOR, "ego"),
                **vars(d),  # a DetectionFrame's fields are the message's
            )
        )
        for f, d in enumerate(read_detection_frames(layout, seq, DETECTOR, list(CATEGORIES), layout.count_frames(seq)))
    ]


def frame_path_us(payloads: list[bytes]) -> np.ndarray:
    """Per timed pass (rows) and frame (columns), the microseconds of its decode, tracking and
    encode; an untimed pass comes first."""
    configs = [TrackerConfig.for_category(c) for c in CATEGORIES]
    took = np.zeros((PASSES + 1, len(payloads)), dtype=np.int64)
    for row in took:
        tracker = StreamTracker(configs, extra_dim=frames.EXTRA_DIM)
        for f, payload in enumerate(payloads):
            start = time.perf_counter_ns()
            detections = codecs.decode(codecs.Detections, payload)
            h = detections.header
            header = codecs.Header(codecs.Tracks.SCHEMA, codecs.Tracks.VERSION, h.stream, f, 1, f, "tracker", "ego")
            tracks, _ = frames.track_frame(tracker, detections, header)
            codecs.encode(tracks)
            row[f] = time.perf_counter_ns() - start
    return took[1:] / 1e3


def line(payloads: list[bytes], seq: str, when: str = "") -> str:
    took = frame_path_us(payloads)
    medians = np.median(took, axis=1)
    return (
        f"host reference{when}: the tracker's frame in this process, hot, no bus (decode, {len(CATEGORIES)} classes, "
        f"encode): median {np.median(medians):.0f} us over {seq}'s {took.shape[1]} frames "
        f"({len(medians)} passes: {medians.min():.0f}-{medians.max():.0f} us; the host's phase moves it with every "
        "figure of the bench: compare commands by it)"
    )
