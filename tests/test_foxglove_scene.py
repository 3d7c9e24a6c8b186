"""mot3d messages -> Foxglove messages (pipeline/foxglove_scene.py), decoded with the schemas the
channels name, as Foxglove decodes them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from foxglove_support import decode, entity_metadata, yaw_of

from pipeline import codecs
from pipeline.foxglove_scene import SceneConverter, id_color, topic_of


def header(cls, frame, stream="0000", frame_id=None, stamp_ns=None):
    return codecs.Header(
        cls.SCHEMA,
        cls.VERSION,
        stream,
        frame,
        1_700_000_000_000_000_000 + 100_000_000 * max(frame, 0) if stamp_ns is None else stamp_ns,
        0,
        "test",
        frame_id or cls.FRAME_ID,
    )


def tracks(frame, ids, xs, yaw=0.3, stream="0000"):
    n = len(ids)
    boxes = np.array([[x, 2.0, -0.8, 4.0, 1.8, 1.5, yaw] for x in xs]).reshape(n, 7)
    return codecs.Tracks(
        header(codecs.Tracks, frame, stream),
        ids=np.array(ids, dtype=np.int64),
        boxes=boxes,
        velocities=np.tile([1.0, 0.5, 0.0], (n, 1)),
        scores=np.full(n, 3.0),
        classes=["Car"] * n,
        hits=np.full(n, 5, dtype=np.int64),
        time_since_update=np.zeros(n, dtype=np.int64),
    )


def pose(frame, x):
    m = np.eye(4)
    m[0, 3] = x
    return codecs.EgoPose(header(codecs.EgoPose, frame), matrix=m)


def as_received(out):
    """Encode a converted message and decode it with the schema of its type (what a client does)."""
    if isinstance(out.message, dict):
        import json

        return decode("json", "", "jsonschema", json.dumps(out.json_schema).encode(), json.dumps(out.message))
    schema = type(out.message).get_schema()
    return decode("protobuf", schema.name, schema.encoding, schema.data, out.message.encode())


def test_topics_follow_the_bus_keys():
    assert topic_of("mot/0000/tracks") == "/0000/tracks"
    assert topic_of("mot/0003/detections/pointrcnn") == "/0003/detections/pointrcnn"
    assert topic_of("mot/@metrics/evaluator/noisy") == "/metrics/evaluator/noisy"
    assert topic_of("mot/@health/tracker") == "/health/tracker"
    assert id_color(7) == id_color(7) and id_color(7) != id_color(8)


def test_tracks_become_cubes_with_id_text_velocity_arrow_and_a_world_trail():
    converter = SceneConverter(trail_frames=3)
    for f in range(4):  # the ego moves 1 m per frame along x; the track stays 10 m ahead of it
        (tf,) = converter.convert("mot/0000/pose/orbslam3", pose(f, float(f)))
        (out,) = converter.convert("mot/0000/tracks", tracks(f, [5, 9], [10.0, 20.0]))
    assert tf.topic == "/0000/tf"
    transform = as_received(tf)
    assert (transform.parent_frame_id, transform.child_frame_id) == ("0000/world", "0000/ego")
    assert transform.translation.x == 3.0 and transform.timestamp.seconds == 1_700_000_000
    assert out.topic == "/0000/tracks"
    update = as_received(out)
    assert [d.type for d in update.deletions] == [1]  # ALL: the previous frame's entities go
    entities = {e.id: e for e in update.entities}
    assert set(entities) == {"track/5", "track/9", "trail/5", "trail/9"}
    car = entities["track/5"]
    assert car.frame_id == "0000/ego" and entity_metadata(car)["frame"] == "3"
    (cube,) = car.cubes
    assert (cube.pose.position.x, cube.pose.position.y, cube.pose.position.z) == (10.0, 2.0, -0.8)
    assert (cube.size.x, cube.size.y, cube.size.z) == (4.0, 1.8, 1.5)
    assert yaw_of(cube.pose.orientation) == pytest.approx(0.3)
    assert car.texts[0].text == "5 Car"
    (arrow,) = car.arrows
    assert yaw_of(arrow.pose.orientation) == pytest.approx(math.atan2(0.5, 1.0))
    assert arrow.shaft_length == pytest.approx(10 * math.hypot(1.0, 0.5))  # 10 frames of motion
    trail = entities["trail/5"]
    assert trail.frame_id == "0000/world"  # in the world, where the car moved 1 m a frame
    assert [p.x for p in trail.lines[0].points] == [11.0, 12.0, 13.0]  # the last 3 frames


def test_a_stream_without_poses_keeps_trails_in_the_ego_frame_for_the_last_frames():
    converter = SceneConverter(trail_frames=5)
    for f in range(2):
        (out,) = converter.convert("mot/0001/tracks", tracks(f, [1], [10.0 + f], stream="0001"))
    trail = {e.id: e for e in as_received(out).entities}["trail/1"]
    assert trail.frame_id == "0001/ego" and [p.x for p in trail.lines[0].points] == [10.0, 11.0]
    (out,) = converter.convert("mot/0001/tracks", tracks(2, [], [], stream="0001"))
    assert len(as_received(out).entities) == 0
    (out,) = converter.convert("mot/0001/tracks", tracks(3, [1], [20.0], stream="0001"))
    trail = {e.id: e for e in as_received(out).entities}["trail/1"]
    assert [p.x for p in trail.lines[0].points] == [10.0, 11.0, 20.0]  # not output for a frame: same id, same trail
    for f in range(4, 9):  # gone for 5 frames (the trail's length): its trail goes
        converter.convert("mot/0001/tracks", tracks(f, [], [], stream="0001"))
    (out,) = converter.convert("mot/0001/tracks", tracks(9, [1], [30.0], stream="0001"))
    assert {e.id for e in as_received(out).entities} == {"track/1"}


def test_point_cloud_keeps_its_bytes_and_its_extrinsic():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(100, 4)).astype(np.float32)
    ego_from_sensor = np.eye(4)
    ego_from_sensor[:3, 3] = [-0.27, 0.0, 0.08]
    cloud = codecs.PointCloud(header(codecs.PointCloud, 2, frame_id="velodyne"), points, None, ego_from_sensor)
    out, tf = SceneConverter().convert("mot/0000/points", cloud)
    msg = as_received(out)
    assert msg.frame_id == "0000/velodyne" and msg.point_stride == 16
    assert [(f.name, f.offset, f.type) for f in msg.fields] == [
        ("x", 0, 7),
        ("y", 4, 7),
        ("z", 8, 7),
        ("intensity", 12, 7),
    ]
    assert msg.data == points.tobytes()
    transform = as_received(tf)
    assert (transform.parent_frame_id, transform.child_frame_id) == ("0000/ego", "0000/velodyne")
    assert (transform.translation.x, transform.translation.z) == (-0.27, 0.08) and transform.rotation.w == 1.0


def test_metrics_lift_the_classes_and_health_fills_a_table():
    metrics = codecs.Metrics(
        header(codecs.Metrics, -1, "@all"),
        final=False,
        iou="3d",
        threshold=0.25,
        frames_evaluated={"0000": 12},
        frames_without_tracks={"0000": 0},
        classes={"car": {"sAMOTA": 0.8, "MOTA": None, "IDS": 2}},
    )
    (out,) = SceneConverter().convert("mot/@metrics/evaluator", metrics)
    value = as_received(out)
    assert (
        out.topic == "/metrics/evaluator"
        and value["car"]["sAMOTA"] == 0.8
        and value["frames_evaluated"] == {"0000": 12}
    )
    converter = SceneConverter()
    for name, dropped in (("viewer", 3), ("tracker", 0)):
        health = codecs.Health(
            header(codecs.Health, -1, "@all"),
            node=name,
            pid=1,
            restarts=0,
            uptime_s=2.04,
            state="running",
            received={"mot3d.tracks": 4, "mot3d.point_cloud": 2},
            published={},
            rejected={},
            gaps={"mot/0000/points": 1},
            publisher_resets={},
            extra={"dropped": dropped},
        )
        node_out, table = converter.convert(f"mot/@health/{name}", health)
    assert node_out.topic == "/health/tracker" and as_received(node_out)["received"]["mot3d.tracks"] == 4
    rows = as_received(table)["nodes"]
    assert table.topic == "/health" and [r["node"] for r in rows] == ["tracker", "viewer"]
    assert rows[1] == {
        "node": "viewer",
        "state": "running",
        "uptime_s": 2.0,
        "restarts": 0,
        "received": 6,
        "published": 0,
        "rejected": 0,
        "gaps": 1,
        "dropped": 3,
    }


def test_end_of_stream_and_source_switches_are_not_shown():
    eos = codecs.EndOfStream(header(codecs.EndOfStream, -1), frames=3, streams=["0000"])
    assert SceneConverter().convert("mot/0000/eos/detector_replay", eos) == []
