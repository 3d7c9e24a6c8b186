"""mot3d messages as Foxglove messages: the one conversion behind the live viewer node, the
recorder's `--foxglove` file and `mot3d record --export-foxglove`, so all three show the same channels.

Foxglove decodes Protobuf, JSON, FlatBuffers, ROS and CDR, not msgpack, so the bus payloads are
converted. One topic per bus key, the key without its `mot/` prefix (and without the `@` of the
run-wide keys):

    /<stream>/points               foxglove.PointCloud   x y z intensity float32, stride 16, in <stream>/velodyne
    /<stream>/detections/<source>  foxglove.SceneUpdate  one cube per detection
    /<stream>/groundtruth          foxglove.SceneUpdate  one cube per object
    /<stream>/tracks               foxglove.SceneUpdate  per track a cube in its id's colour, "id class" text,
                                                         the velocity as an arrow (1 s at 10 Hz), and its trail
    /<stream>/tf                   foxglove.FrameTransform  <stream>/world <- <stream>/ego (poses),
                                                         <stream>/ego <- <stream>/velodyne (`ego_from_sensor`)
    /metrics/<node>[/<source>]     JSON: final, frames_evaluated, ... and one object per class (`/metrics/evaluator.car.sAMOTA`)
    /health/<node>                 JSON: the node's health message
    /health                        JSON: {"nodes": [...]}, one row per node (for a table panel)

Frame ids carry the stream (`0000/ego`), because every stream has its own world. The world <- ego
transform of a stream comes from the first pose source seen on it. Boxes, clouds and transforms
are stamped with the message's `header.stamp_ns`, so Foxglove places each frame's boxes with that
frame's transform. A track's trail is kept in the world frame when its stream has poses (else in
the ego frame): its centres of the last `trail_frames` frames (a track the tracker did not output
for a frame or two keeps its trail: same id, same object).

No zenoh here, and no I/O except through `FoxgloveSink`, which logs the converted messages on
channels of one `foxglove.Context` (a WebSocket server's or an MCAP writer's).
"""

from __future__ import annotations

import colorsys
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline import codecs
from pipeline.scene_style import ARROW_FRAMES, DETECTION_COLOR, GROUNDTRUTH_COLOR, TRACK_ALPHA, TRAIL_FRAMES

# JSON Schemas of the JSON channels (Foxglove shows and plots their fields)
METRICS_JSON_SCHEMA = {
    "title": "mot3d.foxglove.metrics",
    "type": "object",
    "description": "Running metrics of an evaluator: the mot3d.metrics fields, each class's metrics as a top-level object",
    "properties": {
        "stream": {"type": "string"},
        "final": {"type": "boolean"},
        "iou": {"type": "string"},
        "threshold": {"type": "number"},
        "frames_evaluated": {"type": "object", "additionalProperties": {"type": "integer"}},
        "frames_without_tracks": {"type": "object", "additionalProperties": {"type": "integer"}},
    },
    "required": ["final", "iou", "threshold", "frames_evaluated", "frames_without_tracks"],
    "additionalProperties": {
        "type": "object",
        "description": "the metrics of one class (keys of `mot3d eval --json`; fractions 0..1, null if undefined)",
        "additionalProperties": {"type": ["number", "integer", "null"]},
    },
}
_COUNTERS = {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0}}
HEALTH_JSON_SCHEMA = {
    "title": "mot3d.foxglove.health",
    "type": "object",
    "properties": {
        "node": {"type": "string"},
        "pid": {"type": "integer"},
        "restarts": {"type": "integer"},
        "uptime_s": {"type": "number"},
        "state": {"type": "string"},
        "received": _COUNTERS,
        "published": _COUNTERS,
        "rejected": _COUNTERS,
        "gaps": _COUNTERS,
        "publisher_resets": _COUNTERS,
        "extra": {"type": "object"},
    },
    "required": ["node", "pid", "restarts", "uptime_s", "state", "received", "published", "rejected", "gaps"],
}
HEALTH_ROW_KEYS = ("node", "state", "uptime_s", "restarts", "received", "published", "rejected", "gaps", "dropped")
HEALTH_TABLE_JSON_SCHEMA = {
    "title": "mot3d.foxglove.health_table",
    "type": "object",
    "properties": {
        "nodes": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "node": {"type": "string"},
                    "state": {"type": "string"},
                    "uptime_s": {"type": "number"},
                    **{k: {"type": "integer", "minimum": 0} for k in HEALTH_ROW_KEYS[3:]},
                },
                "required": list(HEALTH_ROW_KEYS),
            },
        }
    },
    "required": ["nodes"],
}


@dataclass(frozen=True)
class SceneOutput:
    """One Foxglove message to log: a `foxglove.messages` object, or a dict for a JSON channel
    (then `json_schema` is its channel's JSON Schema)."""

    topic: str
    message: Any
    json_schema: dict | None = None


def topic_of(key: str) -> str:
    """`mot/0000/tracks` -> `/0000/tracks`, `mot/@metrics/evaluator` -> `/metrics/evaluator`."""
    rest = key[len("mot/") :] if key.startswith("mot/") else key
    return "/" + rest.lstrip("@")


def id_color(track_id: int) -> tuple[float, float, float]:
    """A distinct, stable colour per id (golden-ratio hue steps)."""
    hue = (int(track_id) * 0.618033988749895) % 1.0
    return colorsys.hsv_to_rgb(hue, 0.75, 0.95)


def frame_id(stream: str, frame: str) -> str:
    return f"{stream}/{frame}"


@dataclass
class _StreamState:
    pose_source: str | None = None
    poses: dict = field(default_factory=dict)  # frame -> world <- ego (recent frames only)
    trails: dict = field(default_factory=dict)  # track id -> deque of (frame, xyz)


class SceneConverter:
    """Converts decoded bus messages (with the key they came on) to Foxglove messages. Stateful:
    trails, the pose source of each stream, and the latest health per node."""

    def __init__(self, trail_frames: int = TRAIL_FRAMES):
        self.trail_frames = trail_frames
        self._streams: dict[str, _StreamState] = {}
        self._health: dict[str, dict] = {}

    def convert(self, key: str, message: codecs.Message) -> list[SceneOutput]:
        """The Foxglove messages of one bus message ([] for the kinds not shown: end of stream, source switch)."""
        topic = topic_of(key)
        if isinstance(message, codecs.Tracks):
            return [SceneOutput(topic, self._tracks(message))]
        if isinstance(message, codecs.Detections):
            return [SceneOutput(topic, _boxes_update(message, "detection", DETECTION_COLOR))]
        if isinstance(message, codecs.GroundTruth):
            return [SceneOutput(topic, _boxes_update(message, "groundtruth", GROUNDTRUTH_COLOR))]
        if isinstance(message, codecs.PointCloud):
            return self._point_cloud(topic, message)
        if isinstance(message, codecs.EgoPose):
            return self._pose(key, message)
        if isinstance(message, codecs.Metrics):
            return [SceneOutput(topic, metrics_json(message), METRICS_JSON_SCHEMA)]
        if isinstance(message, codecs.Health):
            health = codecs.to_jsonable(codecs.to_obj(message))
            del health["header"]
            self._health[message.node] = health
            return [
                SceneOutput(topic, health, HEALTH_JSON_SCHEMA),
                SceneOutput("/health", self.health_table(), HEALTH_TABLE_JSON_SCHEMA),
            ]
        return []

    def _stream(self, name: str) -> _StreamState:
        return self._streams.setdefault(name, _StreamState())

    # -- per message kind ------------------------------------------------------------------
    def _pose(self, key: str, pose: codecs.EgoPose) -> list[SceneOutput]:
        h = pose.header
        state = self._stream(h.stream)
        source = key.rsplit("/", 1)[1]
        if state.pose_source is None:
            state.pose_source = source
        if source != state.pose_source:
            return []  # one world <- ego per stream: the first pose source seen
        state.poses[h.frame] = pose.matrix
        for f in [f for f in state.poses if f < h.frame - 2 * self.trail_frames]:
            del state.poses[f]
        transform = _transform(h.stamp_ns, frame_id(h.stream, "world"), frame_id(h.stream, "ego"), pose.matrix)
        return [SceneOutput(f"/{h.stream}/tf", transform)]

    def _point_cloud(self, topic: str, cloud: codecs.PointCloud) -> list[SceneOutput]:
        from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud

        h = cloud.header
        sensor = frame_id(h.stream, h.frame_id if h.frame_id != "none" else "ego")
        f32 = PackedElementFieldNumericType.Float32
        out = [
            SceneOutput(
                topic,
                PointCloud(
                    timestamp=_timestamp(h.stamp_ns),
                    frame_id=sensor,
                    pose=_pose_msg(np.zeros(3), 0.0),
                    point_stride=16,
                    fields=[PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate("xyz")]
                    + [PackedElementField(name="intensity", offset=12, type=f32)],
                    data=np.ascontiguousarray(cloud.points, dtype="<f4").tobytes(),
                ),
            )
        ]
        if cloud.ego_from_sensor is not None and sensor != frame_id(h.stream, "ego"):
            out.append(
                SceneOutput(
                    f"/{h.stream}/tf", _transform(h.stamp_ns, frame_id(h.stream, "ego"), sensor, cloud.ego_from_sensor)
                )
            )
        return out

    def _tracks(self, tracks: codecs.Tracks):
        from foxglove.messages import (
            ArrowPrimitive,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            SceneEntity,
            TextPrimitive,
        )

        h = tracks.header
        state = self._stream(h.stream)
        stamp = _timestamp(h.stamp_ns)
        ego, world = frame_id(h.stream, "ego"), frame_id(h.stream, "world")
        pose = state.poses.get(h.frame)
        trail_frame = world if state.pose_source is not None else ego
        entities = []
        for i, track_id in enumerate(tracks.ids.tolist()):
            box = tracks.boxes[i]
            r, g, b = id_color(track_id)
            label = f"{track_id} {tracks.classes[i]}"
            velocity = tracks.velocities[i]
            speed = float(np.hypot(velocity[0], velocity[1]))
            arrows = []
            if speed > 1e-3:
                arrows.append(
                    ArrowPrimitive(
                        pose=_pose_msg(box[:3], math.atan2(velocity[1], velocity[0])),
                        shaft_length=speed * ARROW_FRAMES,
                        shaft_diameter=0.15,
                        head_length=0.6,
                        head_diameter=0.4,
                        color=_color((r, g, b, 1.0)),
                    )
                )
            text = TextPrimitive(
                pose=_pose_msg(box[:3] + [0.0, 0.0, box[5] / 2 + 0.6], 0.0),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_color((r, g, b, 1.0)),
                text=label,
            )
            entities.append(
                _entity(
                    stamp,
                    ego,
                    f"track/{track_id}",
                    h,
                    box,
                    (r, g, b, TRACK_ALPHA),
                    arrows=arrows,
                    texts=[text],
                    metadata={
                        "class": tracks.classes[i],
                        "score": f"{tracks.scores[i]:.3f}",
                        "hits": str(int(tracks.hits[i])),
                    },
                )
            )
            trail = state.trails.setdefault(track_id, deque())
            while trail and trail[0][0] <= h.frame - self.trail_frames:
                trail.popleft()
            if state.pose_source is None:
                trail.append((h.frame, box[:3].copy()))
            elif pose is not None:
                trail.append((h.frame, (pose @ np.r_[box[:3], 1.0])[:3]))
            if len(trail) >= 2:
                entities.append(
                    SceneEntity(
                        timestamp=stamp,
                        frame_id=trail_frame,
                        id=f"trail/{track_id}",
                        lines=[
                            LinePrimitive(
                                type=LinePrimitiveLineType.LineStrip,
                                thickness=0.15,
                                points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for _, p in trail],
                                color=_color((r, g, b, 0.9)),
                            )
                        ],
                    )
                )
        alive = set(tracks.ids.tolist())
        gone = [
            t for t, p in state.trails.items() if t not in alive and (not p or p[-1][0] <= h.frame - self.trail_frames)
        ]
        for track_id in gone:
            del state.trails[track_id]
        return _scene_update(stamp, entities)

    def health_table(self) -> dict:
        rows = []
        for name in sorted(self._health):
            m = self._health[name]
            rows.append(
                {
                    "node": name,
                    "state": m["state"],
                    "uptime_s": round(float(m["uptime_s"]), 1),
                    "restarts": m["restarts"],
                    "received": sum(m["received"].values()),
                    "published": sum(m["published"].values()),
                    "rejected": sum(m["rejected"].values()),
                    "gaps": sum(m["gaps"].values()),
                    "dropped": int(m.get("extra", {}).get("dropped", 0)),
                }
            )
        return {"nodes": rows}


def metrics_json(metrics: codecs.Metrics) -> dict:
    out = {
        "stream": metrics.header.stream,
        "final": metrics.final,
        "iou": metrics.iou,
        "threshold": metrics.threshold,
        "frames_evaluated": metrics.frames_evaluated,
        "frames_without_tracks": metrics.frames_without_tracks,
    }
    for cls, values in metrics.classes.items():
        out.setdefault(cls, values)  # a class named like a field above would be shadowed; KITTI's are not
    return out


# -- Foxglove message helpers ----------------------------------------------------------------
def _timestamp(stamp_ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def _color(rgba):
    from foxglove.messages import Color

    r, g, b, a = (float(v) for v in rgba)
    return Color(r=r, g=g, b=b, a=a)


def _pose_msg(xyz, yaw: float):
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(
        position=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


def _transform(stamp_ns: int, parent: str, child: str, matrix: np.ndarray):
    """FrameTransform parent <- child from a 4x4 matrix."""
    from foxglove.messages import FrameTransform, Quaternion, Vector3
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(matrix)[:3, :3]).as_quat()
    t = np.asarray(matrix)[:3, 3]
    return FrameTransform(
        timestamp=_timestamp(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
    )


def _entity(stamp, frame: str, entity_id: str, header, box, rgba, arrows=(), texts=(), metadata=None):
    from foxglove.messages import CubePrimitive, KeyValuePair, SceneEntity, Vector3

    meta = {"stream": header.stream, "frame": str(header.frame), **(metadata or {})}
    return SceneEntity(
        timestamp=stamp,
        frame_id=frame,
        id=entity_id,
        metadata=[KeyValuePair(key=k, value=v) for k, v in meta.items()],
        cubes=[
            CubePrimitive(
                pose=_pose_msg(box[:3], float(box[6])),
                size=Vector3(x=float(box[3]), y=float(box[4]), z=float(box[5])),
                color=_color(rgba),
            )
        ],
        arrows=list(arrows),
        texts=list(texts),
    )


def _boxes_update(message, kind: str, rgba):
    """Ground truth or detections: one cube per box (the ground truth's ids, the detections' row numbers)."""
    h = message.header
    stamp = _timestamp(h.stamp_ns)
    ego = frame_id(h.stream, "ego")
    ids = message.ids.tolist() if isinstance(message, codecs.GroundTruth) else range(len(message.boxes))
    entities = []
    for i, obj_id in enumerate(ids):
        metadata = {"class": message.classes[i]}
        if isinstance(message, codecs.Detections):
            metadata["score"] = f"{message.scores[i]:.3f}"
        entities.append(_entity(stamp, ego, f"{kind}/{obj_id}", h, message.boxes[i], rgba, metadata=metadata))
    return _scene_update(stamp, entities)


def _scene_update(stamp, entities):
    """Replaces the topic's previous entities: a delete-all at this frame's time, then the new ones."""
    from foxglove.messages import SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate

    return SceneUpdate(
        deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All)], entities=entities
    )


class FoxgloveSink:
    """Logs SceneOutputs on channels of one foxglove.Context, each created on first use: a typed
    channel per Foxglove message type (Protobuf), a JSON channel with the output's JSON Schema."""

    def __init__(self, context):
        self.context = context
        self._channels: dict[str, Any] = {}
        self.logged = 0

    def log(self, out: SceneOutput, log_time_ns: int | None = None) -> None:
        channel = self._channels.get(out.topic)
        if channel is None:
            channel = self._channels[out.topic] = self._channel(out)
        channel.log(out.message, log_time=log_time_ns)
        self.logged += 1

    def _channel(self, out: SceneOutput):
        import foxglove
        import foxglove.channels

        if isinstance(out.message, dict):
            return foxglove.Channel(out.topic, schema=out.json_schema, context=self.context)
        return getattr(foxglove.channels, f"{type(out.message).__name__}Channel")(out.topic, context=self.context)

    @property
    def topics(self) -> list[str]:
        return sorted(self._channels)


class FoxgloveRecordingWriter:
    """A Foxglove-native MCAP file of bus payloads: decodes each, converts it (SceneConverter) and
    writes it with foxglove-sdk's MCAP writer, keeping the given log time. Payloads that do not
    decode are counted in `undecodable` and left out."""

    def __init__(self, path, compression: str | None = "zstd"):  # "zstd", "lz4" or None
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self.path = str(path)
        context = foxglove.Context()
        options = MCAPWriteOptions(
            compression={"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, None: None}[compression],
            profile="",
        )
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=context, writer_options=options)
        self.converter = SceneConverter()
        self.sink = FoxgloveSink(context)
        self.written = 0  # bus messages converted
        self.undecodable = 0

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        try:
            message = codecs.decode_any(payload)
        except codecs.MessageError:
            self.undecodable += 1
            return
        for out in self.converter.convert(key, message):
            self.sink.log(out, log_time_ns)
        self.written += 1

    def close(self) -> None:
        self._writer.close()


@dataclass
class Export:
    source: str
    target: str
    read: int  # bus messages read from the recording
    truncated: bool  # the recording ended before its footer (read up to its last complete chunk)
    logged: int  # Foxglove messages written
    topics: list
    undecodable: int

    def describe(self) -> str:
        state = " (truncated recording: read up to its last complete chunk)" if self.truncated else ""
        left_out = f"; {self.undecodable} undecodable message(s) left out" if self.undecodable else ""
        return (
            f"{self.read} messages of {self.source}{state} -> {self.logged} Foxglove messages on "
            f"{len(self.topics)} channels in {self.target}{left_out}"
        )


def export_recording(source, target) -> Export:
    """A mot3d recording (pipeline/mcap_io.py) as a Foxglove-native MCAP file, message by message."""
    from pathlib import Path

    from pipeline.errors import InputError
    from pipeline.mcap_io import Recording

    recording = Recording(source)
    if Path(target).resolve() == Path(source).resolve():
        raise InputError("the Foxglove file must not overwrite the recording", str(target))
    Path(target).parent.mkdir(parents=True, exist_ok=True)
    writer = FoxgloveRecordingWriter(target)
    read = 0
    try:
        for m in recording.messages():
            writer.write(m.topic, m.data, m.log_time)
            read += 1
    finally:
        writer.close()
    return Export(
        str(source), str(target), read, recording.truncated, writer.sink.logged, writer.sink.topics, writer.undecodable
    )
