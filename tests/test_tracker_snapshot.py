"""A tracker restored from its snapshot continues exactly as the one that wrote it
(nodes/tracker/snapshot.py): same ids, same boxes to the bit, in both modes, with ego motion."""

from __future__ import annotations

import time

import numpy as np
import pytest

from nodes.tracker import snapshot
from nodes.tracker.core import FrameDetections, StreamTracker, TrackerConfig
from nodes.tracker.frames import EXTRA_DIM
from nodes.tracker.node import TrackedStream

CATEGORIES = ("Car", "Pedestrian", "Cyclist")


def frames(n: int, seed: int = 3):
    """Objects moving at constant speed with noise, some missed, and a turning ego."""
    rng = np.random.default_rng(seed)
    start = np.array([[10.0, 2.0, 0.0, 4.0, 1.8, 1.5, 0.1], [20.0, -3.0, 0.0, 0.8, 0.6, 1.7, 1.0]])
    for f in range(n):
        boxes = start + [0.5 * f, 0.1 * f, 0, 0, 0, 0, 0] + rng.normal(0, 0.05, start.shape) * [1, 1, 0, 0, 0, 0, 1]
        keep = rng.random(len(boxes)) > 0.2
        yaw = 0.01 * f
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        pose[:3, 3] = [1.0 * f, 0.05 * f * f, 0]
        extras = rng.random((keep.sum(), EXTRA_DIM))
        yield FrameDetections(boxes[keep], rng.random(keep.sum()) * 5, extras), pose


def step(tracker: StreamTracker, dets: FrameDetections, pose) -> dict:
    return tracker.update({c: dets for c in CATEGORIES}, pose)


@pytest.mark.parametrize("mode", ["default", "reference"])
def test_a_restored_tracker_continues_bit_for_bit(mode):
    configs = [TrackerConfig.for_category(c, mode=mode) for c in CATEGORIES]
    body = np.eye(4)
    body[:3, 3] = [0.3, 0.0, -0.8]
    original = StreamTracker(configs, extra_dim=EXTRA_DIM, reference_body_from_ego=body)
    state = TrackedStream("0000", tracker=original, source="pointrcnn", last_tracked=14, frames_tracked=15)
    data = list(frames(40))
    for dets, pose in data[:15]:
        state.ego_chain(pose, True)
        step(original, dets, pose)
    started = time.perf_counter()
    payload = snapshot.encode(state, configs, EXTRA_DIM)
    encode_s = time.perf_counter() - started
    fields = snapshot.decode(payload, configs, EXTRA_DIM)
    restored = fields["tracker"]
    assert fields["last_tracked"] == 14 and fields["source"] == "pointrcnn"
    np.testing.assert_array_equal(fields["ego_chain"].chained, state.ego_chain.chained)
    shown = 0
    for dets, pose in data[15:]:
        a, b = step(original, dets, pose), step(restored, dets, pose)
        for c in CATEGORIES:
            np.testing.assert_array_equal(a[c].ids, b[c].ids)
            np.testing.assert_array_equal(a[c].boxes, b[c].boxes)  # exactly, not approximately
            np.testing.assert_array_equal(a[c].scores, b[c].scores)
            np.testing.assert_array_equal(a[c].extras, b[c].extras)
            shown += len(a[c].ids)
    assert shown > 20  # there were tracks to compare
    assert len(payload) < 64_000 and encode_s < 0.05


def test_a_snapshot_of_other_settings_is_refused():
    configs = [TrackerConfig.for_category(c) for c in CATEGORIES]
    state = TrackedStream("0000", tracker=StreamTracker(configs, extra_dim=EXTRA_DIM))
    payload = snapshot.encode(state, configs, EXTRA_DIM)
    with pytest.raises(snapshot.SnapshotError, match="other settings"):
        snapshot.decode(payload, configs[:1], EXTRA_DIM)
    with pytest.raises(snapshot.SnapshotError, match="unreadable|format"):
        snapshot.decode(payload[:-10], configs, EXTRA_DIM)
