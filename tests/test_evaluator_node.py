"""The evaluator node's frame bookkeeping, fed messages directly (its session is on a real hub)."""

import dataclasses
import time

import numpy as np
import pytest

from nodes.evaluator.node import EvaluatorNode
from nodes.evaluator.settings import EvaluatorNodeConfig
from pipeline import bus, codecs

CAR = np.array([[10.0, 2.0, 0.8, 4.0, 1.8, 1.6, 0.1]])


def header(cls, frame: int, source: str) -> codecs.Header:
    return codecs.Header(cls.SCHEMA, cls.VERSION, "0000", frame, time.time_ns(), frame, source, "ego")


def groundtruth(frame: int) -> codecs.GroundTruth:
    return codecs.GroundTruth(
        header(codecs.GroundTruth, frame, "detector_replay"),
        ids=np.array([1]),
        boxes=CAR,
        classes=["Car"],
        truncation=np.zeros(1),
        occlusion=np.zeros(1),
        alpha=np.zeros(1),
        bbox2d=np.array([[0.0, 0.0, 50.0, 50.0]]),
        dontcare_bbox2d=np.zeros((0, 4)),
    )


def tracks(frame: int) -> codecs.Tracks:
    return codecs.Tracks(
        header(codecs.Tracks, frame, "tracker"),
        ids=np.array([4]),
        boxes=CAR,
        velocities=np.zeros((1, 3)),
        scores=np.ones(1),
        classes=["Car"],
        hits=np.array([frame + 1]),
        time_since_update=np.zeros(1, dtype=np.int64),
        bbox2d=np.array([[0.0, 0.0, 50.0, 50.0]]),
        alpha=np.zeros(1),
    )


def end_of_stream(frames: int) -> codecs.EndOfStream:
    return codecs.EndOfStream(header(codecs.EndOfStream, -1, "tracker"), frames=frames, streams=["0000"])


@pytest.fixture
def evaluator():
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    node = bus.BusNode("evaluator", endpoint, announce=False)
    yield EvaluatorNode(EvaluatorNodeConfig(categories="Car", endpoint=endpoint), node)
    node.close()
    hub.close()


@pytest.mark.pipeline
def test_a_frame_whose_ground_truth_was_lost_is_skipped_and_the_stream_still_ends(evaluator):
    for frame in (0, 1, 3, 4):  # frame 2's ground truth never arrives
        evaluator.handle(bus.Received("", groundtruth(frame)))
    for frame in range(5):
        evaluator.handle(bus.Received("", tracks(frame)))
    evaluator.handle(bus.Received("", end_of_stream(5)))
    assert evaluator.done()
    state = evaluator.streams["0000"]
    assert (state.next_frame, state.without_groundtruth, state.without_tracks) == (5, 1, 0)
    assert evaluator.node.extra["frames_without_groundtruth"] == 1
    evaluator.finish()  # run_node's last step: the final metrics (every decided frame in the engine)
    car = evaluator.engine.metrics().metrics["car"]
    # four frames evaluated, each with its car matched by the same track; frame 2's track is not a false positive
    assert (car["TP"], car["FP"], car["FN"], car["IDS"]) == (4, 0, 0, 0)


@pytest.mark.pipeline
def test_the_newest_frame_waits_for_its_ground_truth_until_the_stream_ends(evaluator):
    evaluator.handle(bus.Received("", groundtruth(0)))
    evaluator.handle(bus.Received("", tracks(0)))
    evaluator.handle(bus.Received("", tracks(1)))  # its ground truth may still be on the way
    state = evaluator.streams["0000"]
    assert (state.next_frame, state.without_groundtruth) == (1, 0)
    evaluator.handle(bus.Received("", groundtruth(1)))
    evaluator.handle(bus.Received("", end_of_stream(2)))
    assert evaluator.done() and (state.next_frame, state.without_groundtruth) == (2, 0)


@pytest.mark.pipeline
def test_decided_frames_are_evaluated_in_batches_before_each_metrics_message(evaluator):
    for frame in range(5):
        evaluator.handle(bus.Received("", groundtruth(frame)))
        evaluator.handle(bus.Received("", tracks(frame)))
        evaluator.tick()
    state = evaluator.streams["0000"]
    assert state.next_frame == 5 and [f for f, _, _ in state.batch] == [0, 1, 2, 3, 4]
    assert evaluator.engine.n_frames == 0
    start = time.monotonic()
    evaluator.publish_metrics(final=False)
    took = time.monotonic() - start
    assert evaluator.engine.n_frames == 5 and state.batch == []
    assert 0 < evaluator.node.extra["metrics_s"] <= took  # health: the last computation's seconds
    car = evaluator.engine.metrics().metrics["car"]
    assert (car["TP"], car["FP"], car["FN"], car["IDS"]) == (5, 0, 0, 0)


def on_stream(message, stream: str, streams: list[str] | None = None):
    """`message` of stream `stream` (an end of stream or announcement listing `streams`)."""
    message.header = dataclasses.replace(message.header, stream=stream)
    if streams is not None:
        message.streams = streams
    return message


def stream_frames(evaluator, stream: str, frames: int, streams: list[str]) -> None:
    """Each frame's ground truth and tracks of `stream`, then the tracker's end of it."""
    for frame in range(frames):
        evaluator.handle(bus.Received("", on_stream(groundtruth(frame), stream)))
        evaluator.handle(bus.Received("", on_stream(tracks(frame), stream)))
    evaluator.handle(bus.Received("", on_stream(end_of_stream(frames), stream, streams)))


@pytest.mark.pipeline
def test_announced_streams_are_evaluated_in_their_order_whatever_order_their_frames_arrive(evaluator):
    run = ["0001", "0000"]
    start = codecs.StreamStart(header(codecs.StreamStart, -1, "detector_replay"), frames=3, streams=run)
    evaluator.handle(bus.Received("", on_stream(start, "0001")))
    stream_frames(evaluator, "0000", 3, run)  # all of the second stream first: it waits for the first
    assert evaluator.streams["0000"].next_frame == 0 and evaluator.engine.n_frames == 0
    stream_frames(evaluator, "0099", 2, ["0099"])  # a stream nobody announced is evaluated as it comes
    assert evaluator.streams["0099"].done and evaluator.streams["0099"].next_frame == 2
    stream_frames(evaluator, "0001", 2, run)  # the first one ends: the second goes right after it
    assert [(evaluator.streams[s].done, evaluator.streams[s].next_frame) for s in run] == [(True, 2), (True, 3)]
    assert evaluator.done() and evaluator.engine.n_frames == 7
    again = codecs.StreamStart(header(codecs.StreamStart, -1, "detector_replay"), frames=1, streams=["0002"])
    evaluator.handle(bus.Received("", on_stream(again, "0002")))  # a new announcement: its streams in order
    stream_frames(evaluator, "0002", 1, ["0002"])
    assert evaluator.streams["0002"].done and evaluator.done()


def test_groundtruth_objects_put_each_frames_dontcare_regions_after_its_objects():
    from nodes.evaluator.node import groundtruth_objects

    def frame(f: int, ids: list[int], regions: int) -> codecs.GroundTruth:
        n = len(ids)
        return codecs.GroundTruth(
            header(codecs.GroundTruth, f, "detector_replay"),
            ids=np.array(ids, dtype=np.int64),
            boxes=np.array([[f, i, 0.0, 4.0, 1.8, 1.6, 0.0] for i in ids]).reshape(n, 7),
            classes=["Pedestrian" if i % 2 else "Car" for i in ids],
            truncation=np.full(n, 1.0),
            occlusion=np.full(n, 2.0),
            alpha=np.zeros(n),
            bbox2d=np.array([[f, i, f + 10.0, i + 10.0] for i in ids]).reshape(n, 4),
            dontcare_bbox2d=np.array([[f, 100.0 + r, f + 5.0, 105.0 + r] for r in range(regions)]).reshape(regions, 4),
        )

    objects = groundtruth_objects(
        [(4, frame(4, [7, 8], 1), None), (5, frame(5, [], 2), None), (6, frame(6, [3], 0), None)]
    )
    assert objects.frame.tolist() == [4, 4, 4, 5, 5, 6]
    assert objects.track_id.tolist() == [7, 8, -1, -1, -1, 3]
    assert objects.obj_type.tolist() == ["pedestrian", "car", "dontcare", "dontcare", "dontcare", "pedestrian"]
    assert objects.bbox2d[:, :2].tolist() == [[4, 7], [4, 8], [4, 100], [5, 100], [5, 101], [6, 3]]
    assert objects.boxes[:, :2].tolist() == [[4, 7], [4, 8], [0, 0], [0, 0], [0, 0], [6, 3]]
    assert objects.truncated.tolist() == [1, 1, 0, 0, 0, 1] and objects.occluded.tolist() == [2, 2, 0, 0, 0, 2]


def test_kitti_precision_is_the_value_a_result_file_stores_bit_for_bit():
    from nodes.evaluator.node import kitti_precision

    rng = np.random.default_rng(0)
    values = np.concatenate(
        [
            rng.normal(0, 1, 200_000),
            rng.normal(0, 100, 200_000),
            rng.normal(0, 1e-5, 50_000),
            (rng.integers(-(10**9), 10**9, 200_000) + 0.5) / 1e6,  # next to the half-way points
            rng.integers(-(10**9), 10**9, 50_000) / 1e6,
            [0.0078125, -0.0078125, 0.0, -0.0, 1e-9, -1e-9, 123.4565, 1e12, -1e15, 3e300],  # ties, zeros, huge
        ]
    )
    want = np.array([float(f"{v:f}") for v in values.tolist()])
    got = kitti_precision(values.reshape(-1, 10)).reshape(-1)
    np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))  # same bits, signed zeros too


def feed_tracks_at_10_hz(evaluator, frames, clock_offset_s: float) -> float:
    """Tracks of `frames` handled 2 ms after each frame's time, 100 ms apart in real time (the
    cadence is learnt as they arrive), stamped by a clock `clock_offset_s` ahead of this host's;
    returns this host's clock right after the last one."""
    start = time.time()
    for k, frame in enumerate(frames):
        at = start + k * 0.1
        time.sleep(max(0.0, at + 0.002 - time.time()))
        message = tracks(frame)
        message.header.stamp_ns = int((at + clock_offset_s) * 1e9)  # the stamping host's clock
        evaluator.handle(bus.Received("", message))
    return at + 0.002


@pytest.mark.pipeline
@pytest.mark.parametrize("clock_offset_s", [0.0, 5.0, -3.0])
def test_running_metrics_come_early_only_when_they_end_before_the_next_frame(evaluator, clock_offset_s):
    """Computed while the next frame is on its way they delay it (pipeline/cadence.py): in the
    last two frame intervals before they are due, they come when they will end before it, and
    ones too long to end before it anywhere come right after a frame's tracks. Alike when the
    stamps come from a host whose clock is seconds ahead or behind (cadence.StampClock)."""
    wall = feed_tracks_at_10_hz(evaluator, range(10), clock_offset_s)
    evaluator.frame_cadence.job_took(0.025)  # the last ones took 25 ms: they are given 50
    due = evaluator._next_metrics
    assert evaluator.metrics_due(due - 0.15, wall)  # they would end 50 ms before the next tracks
    assert not evaluator.metrics_due(due - 0.15, wall + 0.05)  # right when they come
    assert not evaluator.metrics_due(due - 0.25, wall)  # more than two frame intervals early
    assert evaluator.metrics_due(due, wall + 0.05)  # at --period they come anyway
    for _ in range(16):
        evaluator.frame_cadence.job_took(0.060)  # twice 60 ms fits no frame interval: they are given 80 ms
    assert evaluator.metrics_due(due - 0.15, wall)  # right after a frame's tracks: 100 ms left
    assert not evaluator.metrics_due(due - 0.15, wall + 0.025)  # 75 ms left


@pytest.mark.pipeline
def test_after_a_switch_to_a_detector_on_a_host_3_s_behind_the_metrics_are_placed_at_once(evaluator):
    """Its deliveries look 3 s longer: without a fresh StampClock the least of the last 64 would
    stay the first detector's, and the stream would look stopped for 6.4 s."""
    feed_tracks_at_10_hz(evaluator, range(10), 0.0)
    switch = codecs.SourceSwitch(header(codecs.SourceSwitch, 10, "tracker"), detector="remote", previous="pointrcnn")
    evaluator.handle(bus.Received("", switch))
    wall = feed_tracks_at_10_hz(evaluator, range(10, 13), -3.0)
    evaluator.frame_cadence.job_took(0.025)
    due = evaluator._next_metrics
    assert evaluator.metrics_due(due - 0.15, wall)  # right after the last frame's tracks
    assert not evaluator.metrics_due(due - 0.15, wall + 0.05)  # into the next one


@pytest.mark.pipeline
def test_running_metrics_take_at_most_their_duty_of_a_core(evaluator):
    """They cover every frame so far, so their computation grows with the streams; past
    --metrics-duty (0.1) of --period (1 s) their period grows instead of their share of a core."""
    assert evaluator.metrics_period(0.05) == 1.0 and evaluator.node.extra["metrics_period_s"] == 1.0
    assert evaluator.metrics_period(0.3) == pytest.approx(3.0) and evaluator.node.extra["metrics_period_s"] == 3.0
    for frame in range(3):
        evaluator.handle(bus.Received("", groundtruth(frame)))
        evaluator.handle(bus.Received("", tracks(frame)))
    evaluator.publish_metrics(final=False)  # a process's first loads the solver and compiled code (0.5 s)
    evaluator.publish_metrics(final=False)
    took = evaluator.node.extra["metrics_s"]
    assert evaluator._next_metrics - time.monotonic() <= max(1.0, took / 0.1)
    assert evaluator.node.extra["metrics_period_s"] == 1.0  # these took far less than 0.1 s
