"""tracker: the AB3DMOT core (nodes/tracker/core.py) per stream and category, over the bus.

Subscribes to mot/*/detections/<detector> (and mot/*/pose/<ego> with --ego), runs one
StreamTracker per stream and publishes each frame's tracks of every category on
mot/<stream>/tracks (categories in the configured order, as `mot3d track` writes them). When the
upstream node (--eos-from) ends a stream, it forwards the end on mot/<stream>/eos/<name>; it
exits once every stream the upstream announced has ended. A restarted tracker (the launcher
sets MOT3D_RESTARTS) starts its ids at 1 + restarts * 1,000,000 so ids stay unique per stream.
"""
from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field

import numpy as np

from nodes.tracker.core import FrameDetections, StreamTracker, TrackerConfig
from pipeline import bus, codecs
from pipeline.formats.dataset import parse_categories

log = logging.getLogger("mot3d.tracker")
EXTRA_DIM = 5  # per-detection alpha, x1, y1, x2, y2 carried to the tracks
IDS_PER_RESTART = 1_000_000


@dataclass
class TrackerNodeConfig:
    detector: str = "pointrcnn"
    categories: str = "Car,Pedestrian,Cyclist"
    mode: str = "default"
    ego: str = "none"  # pose source to compensate ego motion with ("none" or e.g. "orbslam3")
    eos_from: str = "detector_replay"  # node whose end-of-stream messages end our streams
    name: str = "tracker"
    endpoint: str = bus.DEFAULT_ENDPOINT


@dataclass
class StreamState:
    name: str
    tracker: StreamTracker | None = None
    pending: dict = field(default_factory=dict)  # frame -> Detections waiting for their pose
    poses: dict = field(default_factory=dict)  # frame -> EgoPose not used yet
    ended: bool = False


class TrackerNode:
    def __init__(self, config: TrackerNodeConfig, node: bus.BusNode):
        self.config = config
        self.node = node
        self.categories = parse_categories(config.categories)
        self.configs = [TrackerConfig.for_category(c, mode=config.mode) for c in self.categories]
        self.streams: dict[str, StreamState] = {}
        self.expected_streams: set[str] | None = None
        self.first_id = 1 + node.restarts * IDS_PER_RESTART

    def subscribe(self) -> None:
        self.node.subscribe(f"mot/*/detections/{self.config.detector}", codecs.Detections)
        if self.config.ego != "none":
            self.node.subscribe(f"mot/*/pose/{self.config.ego}", codecs.EgoPose)
        self.node.subscribe(f"mot/*/eos/{self.config.eos_from}", codecs.EndOfStream)

    def done(self) -> bool:
        return self.expected_streams is not None and all(s in self.streams and self.streams[s].ended for s in self.expected_streams)

    def handle(self, message: codecs.Message) -> None:
        stream = message.header.stream
        state = self.streams.get(stream) or self.streams.setdefault(stream, StreamState(stream))
        if isinstance(message, codecs.Detections):
            state.pending[message.header.frame] = message
        elif isinstance(message, codecs.EgoPose):
            state.poses[message.header.frame] = message
        elif isinstance(message, codecs.EndOfStream):
            self.end_stream(state, message)
            return
        self.process_ready(state)

    def process_ready(self, state: StreamState, flush: bool = False) -> None:
        """Track the pending frames, in order, whose pose is in (all of them when flushing)."""
        for frame in sorted(state.pending):
            pose = state.poses.pop(frame, None)
            if self.config.ego != "none" and pose is None and not flush:
                return
            if self.config.ego != "none" and pose is None:
                log.warning("stream %s frame %d: no pose arrived; tracked without ego compensation", state.name, frame)
            self.track(state, state.pending.pop(frame), pose)
        for frame in [f for f in state.poses if state.pending and f < min(state.pending)]:
            del state.poses[frame]

    def track(self, state: StreamState, dets: codecs.Detections, pose: codecs.EgoPose | None) -> None:
        matrix = pose.matrix if pose is not None and pose.valid else None
        if state.tracker is None:
            body = pose.body_from_ego if pose is not None else None
            state.tracker = StreamTracker(self.configs, extra_dim=EXTRA_DIM, reference_body_from_ego=body, first_id=self.first_id)
        per_category = split_by_class(dets, self.categories)
        ignored = len(dets.classes) - sum(len(d) for d in per_category.values())
        if ignored:
            self.node.extra["ignored_detections"] = self.node.extra.get("ignored_detections", 0) + ignored
        outputs = state.tracker.update(per_category, matrix)
        sets = [outputs[c] for c in self.categories]
        extras = np.concatenate([s.extras for s in sets])
        h = dets.header
        tracks = codecs.Tracks(
            header=self.node.header(codecs.Tracks, h.stream, h.frame, h.stamp_ns),
            ids=np.concatenate([s.ids for s in sets]), boxes=np.concatenate([s.boxes for s in sets]),
            velocities=np.concatenate([s.velocities for s in sets]), scores=np.concatenate([s.scores for s in sets]),
            classes=[c for c, s in zip(self.categories, sets) for _ in range(len(s))],
            hits=np.concatenate([s.hits for s in sets]), time_since_update=np.concatenate([s.time_since_update for s in sets]),
            alpha=extras[:, 0], bbox2d=extras[:, 1:5])
        self.node.publish(bus.tracks_key(h.stream), tracks)

    def end_stream(self, state: StreamState, eos: codecs.EndOfStream) -> None:
        self.process_ready(state, flush=True)
        state.ended = True
        stream = eos.header.stream
        self.expected_streams = set(eos.streams)
        self.node.publish(bus.eos_key(stream, self.node.name),
                          codecs.EndOfStream(self.node.header(codecs.EndOfStream, stream, -1), frames=eos.frames, streams=eos.streams))
        log.info("stream %s ended (%d frames upstream, %d tracks messages published so far)", stream, eos.frames,
                 self.node.published.get(codecs.Tracks.SCHEMA, 0))


def split_by_class(dets: codecs.Detections, categories: list[str]) -> dict[str, FrameDetections]:
    classes = np.asarray(dets.classes, dtype=object)
    n = len(classes)
    alpha = dets.alpha if dets.alpha is not None else np.zeros(n)
    bbox2d = dets.bbox2d if dets.bbox2d is not None else np.zeros((n, 4))
    extras = np.concatenate([alpha[:, None], bbox2d], axis=1)
    out = {}
    for category in categories:
        rows = classes == category
        out[category] = FrameDetections(dets.boxes[rows], dets.scores[rows], extras[rows])
    return out


def run(config: TrackerNodeConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint)
    try:
        tracker = TrackerNode(config, node)
        tracker.subscribe()
        log.info("tracking %s (%s mode, ego %s) from detections/%s; ids from %d", ", ".join(tracker.categories), config.mode,
                 config.ego, config.detector, tracker.first_id)
        while not tracker.done():
            received = node.receive(timeout=1.0)
            if received is not None:
                tracker.handle(received.message)
        log.info("all %d stream(s) ended; %d tracks messages published", len(tracker.expected_streams),
                 node.published.get(codecs.Tracks.SCHEMA, 0))
    finally:
        node.close()
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = TrackerNodeConfig()
    p.add_argument("--detector", default=d.detector, help=f"detection source to subscribe to (default: {d.detector})")
    p.add_argument("--categories", default=d.categories, help=f"comma-separated (default: {d.categories})")
    p.add_argument("--mode", default=d.mode, choices=["default", "reference"], help="tracker mode (default: default)")
    p.add_argument("--ego", default=d.ego, help="pose source for ego-motion compensation, or none (default: none)")
    p.add_argument("--eos-from", default=d.eos_from, help=f"node whose end-of-stream ends ours (default: {d.eos_from})")
    p.add_argument("--name", default=d.name, help=f"node name (default: {d.name})")
    p.add_argument("--endpoint", default=d.endpoint, help=f"hub endpoint (default: {d.endpoint})")


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("tracker", __doc__, add_arguments, lambda args: run(TrackerNodeConfig(**vars(args))), argv)
