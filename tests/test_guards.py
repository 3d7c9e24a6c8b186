"""The edge checks (pipeline/guards.py) one reason at a time, and the rate-limited log, on
hand-made messages (no bus)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import codecs, guards

KEY = "mot/0000/detections/pointrcnn"


def header(cls, stream="0000", frame=0, source="detector_replay") -> codecs.Header:
    if cls is codecs.Detections:
        source = "pointrcnn"  # the source chunk of KEY
    return codecs.Header(cls.SCHEMA, cls.VERSION, stream, frame, 1, 0, source, cls.FRAME_ID or "none")


def detections(frame=0, stream="0000", sizes=(4.0, 1.8, 1.5), classes=("Car",)) -> codecs.Detections:
    n = len(classes)
    boxes = np.zeros((n, 7))
    boxes[:, 3:6] = sizes
    return codecs.Detections(header(codecs.Detections, stream, frame), boxes, np.ones(n), list(classes))


def start(stream="0000", frames=10, streams=("0000", "0002")) -> codecs.StreamStart:
    return codecs.StreamStart(header(codecs.StreamStart, stream, -1), frames=frames, streams=list(streams))


def end(stream="0000", frames=10, streams=("0000", "0002"), source="detector_replay") -> codecs.EndOfStream:
    return codecs.EndOfStream(header(codecs.EndOfStream, stream, -1, source), frames=frames, streams=list(streams))


def rejects(guard: guards.EdgeGuard, key: str, message, session=None) -> str:
    with pytest.raises(codecs.MessageError) as err:
        guard.check(key, message, session)
    return err.value.reason


def test_a_valid_stream_passes_every_check():
    guard = guards.EdgeGuard()
    guard.check("mot/0000/start/detector_replay", start())
    for f in range(10):
        guard.check(KEY, detections(f))
    guard.check("mot/0000/eos/detector_replay", end())


@pytest.mark.parametrize(
    "key, stream, source, problem",
    [
        (KEY, "9999", "x", "header.stream is '9999'"),
        ("mot/0000/eos/detector_replay", "0000", "intruder", "header.source is 'intruder'"),
        ("mot/@health/tracker", "0000", "tracker", "header.stream is '0000'"),
        ("mot/@metrics/evaluator/noisy", "@all", "evaluator", None),
        ("mot/0000/detections/pointrcnn", "0000", "detector_replay", "header.source is 'detector_replay'"),
        ("mot/0000/detections/pointrcnn", "0000", "pointrcnn", None),  # the detector the key names
        ("mot/0000/pose/orbslam3", "0000", "detector_replay", None),  # a pose key names its source, not the node
        ("test/private", "anything", "x", None),
    ],
)
def test_the_header_must_agree_with_the_key(key, stream, source, problem):
    found = guards.key_disagreement(key, stream, source)
    assert (found is None) if problem is None else problem in found


@pytest.mark.parametrize("sizes", [(0.0, 1.8, 1.5), (4.0, -1.0, 1.5), (4.0, 1.8, 51.0)])
def test_box_sizes_must_be_positive_and_not_absurd(sizes):
    assert rejects(guards.EdgeGuard(), KEY, detections(sizes=sizes)) == "bad_size"


def test_classes_must_be_kitti_types():
    assert rejects(guards.EdgeGuard(), KEY, detections(classes=("Car", "Spaceship"))) == "unknown_class"
    guards.EdgeGuard().check(KEY, detections(classes=("Van", "Person_sitting", "Tram")))


def test_announced_streams_and_frame_ranges():
    guard = guards.EdgeGuard()
    guard.check("mot/0000/start/detector_replay", start(frames=10))
    assert rejects(guard, KEY, detections(10)) == "frame_out_of_range"
    assert rejects(guard, KEY, detections(-1)) == "frame_out_of_range"
    assert rejects(guard, "mot/zzzz/detections/pointrcnn", detections(0, "zzzz")) == "unknown_stream"
    assert rejects(guard, "mot/0000/start/detector_replay", start(frames=11)) == "end_mismatch"
    guard.check("mot/0000/start/detector_replay", start(frames=10))  # the same announcement again


def test_without_announcement_a_frame_far_beyond_the_newest_is_out_of_range():
    guard = guards.EdgeGuard()
    guard.check(KEY, detections(5))
    guard.check(KEY, detections(5 + guards.MAX_FRAME_JUMP))
    assert rejects(guard, KEY, detections(10 + 2 * guards.MAX_FRAME_JUMP)) == "frame_out_of_range"


def test_duplicates_are_per_publisher_session():
    guard = guards.EdgeGuard()
    guard.check(KEY, detections(3), "a/1")
    assert rejects(guard, KEY, detections(3), "a/1") == "duplicate"
    guard.check(KEY, detections(3), "b/7")  # another session (a restarted publisher) may send it again


def test_ends_of_stream_that_disagree_are_rejected():
    guard = guards.EdgeGuard()
    for f in range(6):
        guard.check(KEY, detections(f))
    assert rejects(guard, "mot/0000/eos/detector_replay", end(frames=5)) == "end_mismatch"  # frame 5 came
    assert rejects(guard, "mot/0000/eos/detector_replay", end(streams=("0002",))) == "end_mismatch"
    guard.check("mot/0000/start/detector_replay", start(frames=10))
    assert rejects(guard, "mot/0000/eos/detector_replay", end(frames=12)) == "end_mismatch"
    guard.check("mot/0000/eos/detector_replay", end(frames=10))
    assert rejects(guard, "mot/0000/eos/detector_replay", end(frames=10)) == "duplicate"


def test_every_reason_the_guard_gives_is_a_documented_reject_reason():
    for reason in ("too_large", "key_mismatch", "bad_size", "unknown_class", "unknown_stream"):
        assert reason in codecs.REJECT_REASONS
    for reason in ("frame_out_of_range", "duplicate", "end_mismatch", "unknown_source"):
        assert reason in codecs.REJECT_REASONS
