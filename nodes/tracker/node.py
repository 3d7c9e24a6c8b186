"""tracker: the AB3DMOT core (nodes/tracker/core.py) per stream and category, over the bus.

Subscribes to mot/*/detections/* (and mot/*/pose/<ego> with --ego; in the default mode poses
marked not valid are bridged by nodes/tracker/ego.py's EgoPoseChain, counted in the health
extra `unreliable_poses` and logged when they turn unreliable and recover), tracks the detections of
its active source (--detector at the start), runs one StreamTracker per stream and publishes
each frame's tracks of every category on mot/<stream>/tracks (categories in the configured
order, as `mot3d track` writes them). The source can be switched while running, with a query on
mot/@control/<name> (pipeline/control.py): the switch takes effect at the next frame, announced
by a mot3d.source_switch message on mot/<stream>/source/<name> (also sent at each stream's first
frame). The last frames of the other sources are kept so the switch needs no extra frame. When the
upstream node (--eos-from) ends a stream, it forwards the end on mot/<stream>/eos/<name>; it
exits once every stream the upstream announced has ended. A restarted tracker (the launcher
sets MOT3D_RESTARTS) starts its ids at 1 + restarts * 1,000,000 so ids stay unique per stream.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from nodes.tracker.core import FrameDetections, StreamTracker, TrackerConfig
from nodes.tracker.ego import EgoPoseChain
from nodes.tracker.frames import EXTRA_DIM, split_by_class, tracks_message
from pipeline import bus, codecs, control
from pipeline.formats.dataset import parse_categories

log = logging.getLogger("mot3d.tracker")
IDS_PER_RESTART = 1_000_000
OTHER_SOURCE_FRAMES = 16  # frames kept per inactive detection source, for a switch to start from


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
    frames_tracked: int = 0
    source: str = ""  # active detection source
    other_sources: dict = field(default_factory=dict)  # source -> frame -> Detections (the last frames)
    next_source: str | None = None  # requested, applied at the next frame
    announce_previous: str | None = ""  # not None: announce the source (switched from this) with the next tracks
    last_tracked: int = -1
    ego_chain: EgoPoseChain = field(default_factory=EgoPoseChain)  # default mode: trusted ego motion only
    poses_reliable: bool = True  # whether the last pose was valid (to log when that changes)


class TrackerNode:
    def __init__(self, config: TrackerNodeConfig, node: bus.BusNode):
        self.config = config
        self.node = node
        self.categories = parse_categories(config.categories)
        self.configs = [
            TrackerConfig.for_category(c, mode=config.mode, compensated=config.ego != "none") for c in self.categories
        ]
        self.streams: dict[str, StreamState] = {}
        self.expected_streams: set[str] | None = None
        self.first_id = 1 + node.restarts * IDS_PER_RESTART
        self.default_source = config.detector
        self._requests: list[control.SwitchRequest] = []
        self._requests_lock = threading.Lock()

    def subscribe(self) -> None:
        self.node.subscribe("mot/*/detections/*", codecs.Detections)
        self._control = self.node.session.declare_queryable(control.control_key(self.node.name), self.on_control)
        if self.config.ego != "none":
            self.node.subscribe(f"mot/*/pose/{self.config.ego}", codecs.EgoPose)
        self.node.subscribe(f"mot/*/eos/{self.config.eos_from}", codecs.EndOfStream)

    def done(self) -> bool:
        return self.expected_streams is not None and all(
            s in self.streams and self.streams[s].ended for s in self.expected_streams
        )

    def on_control(self, query) -> None:
        """A switch request (zenoh thread): queued for the main loop, answered at once."""
        try:
            request = control.SwitchRequest.parse(query.payload.to_bytes() if query.payload is not None else b"")
        except ValueError as exc:
            query.reply_err(str(exc))
            return
        with self._requests_lock:
            self._requests.append(request)
        previous = {
            name: {"source": st.source, "last_frame": st.last_tracked} for name, st in list(self.streams.items())
        }
        reply = {"ok": True, "detector": request.detector, "stream": request.stream, "previous": previous}
        query.reply(query.key_expr, json.dumps(reply))
        log.info("switch to detections/%s requested (%s)", request.detector, request.stream or "every stream")

    def apply_requests(self) -> None:
        with self._requests_lock:
            requests, self._requests = self._requests, []
        for request in requests:
            if request.stream is None:
                self.default_source = request.detector
            for state in self.streams.values():
                if request.stream in (None, state.name):
                    state.next_source = request.detector

    def switch_source(self, state: StreamState) -> None:
        """Make the requested source the active one from the next untracked frame on."""
        new, old = state.next_source, state.source
        state.next_source = None
        if new == old:
            return
        kept = state.other_sources.setdefault(old, {})
        kept.update(state.pending)
        state.pending = {f: d for f, d in state.other_sources.pop(new, {}).items() if f > state.last_tracked}
        state.source, state.announce_previous = new, old
        log.info("stream %s: detections/%s from frame %d on (was %s)", state.name, new, state.last_tracked + 1, old)

    def handle(self, message: codecs.Message, key: str = "") -> None:
        stream = message.header.stream
        state = self.streams.get(stream)
        if state is None:
            state = self.streams[stream] = StreamState(stream, source=self.default_source)
        self.apply_requests()
        if state.next_source is not None:
            self.switch_source(state)
        if isinstance(message, codecs.Detections):
            source = key.rsplit("/", 1)[1]
            if source != state.source:
                self.keep_other(state, source, message)
                return
            if message.header.frame <= state.last_tracked:  # a switched-to source lagging behind
                self.node.extra["late_detections"] = self.node.extra.get("late_detections", 0) + 1
                return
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

    def keep_other(self, state: StreamState, source: str, message: codecs.Detections) -> None:
        frames = state.other_sources.setdefault(source, {})
        frames[message.header.frame] = message
        for frame in sorted(frames)[:-OTHER_SOURCE_FRAMES]:
            del frames[frame]

    def announce_source(self, state: StreamState, frame: int, stamp_ns: int) -> None:
        message = control.SourceSwitch(
            self.node.header(control.SourceSwitch, state.name, frame, stamp_ns),
            detector=state.source,
            previous=state.announce_previous,
        )
        self.node.publish(control.source_key(state.name, self.node.name), message)
        state.announce_previous = None

    def ego_matrix(self, state: StreamState, pose: codecs.EgoPose | None) -> np.ndarray | None:
        """The pose to compensate this frame with. Default mode: through the stream's EgoPoseChain
        (unreliable poses bridged at constant velocity); reference mode: valid poses only."""
        if pose is None:
            return None
        if pose.valid != state.poses_reliable:
            state.poses_reliable = pose.valid
            if pose.valid:
                log.info(
                    "stream %s frame %d: ego poses (%s) reliable again", state.name, pose.header.frame, self.config.ego
                )
            else:
                log.warning(
                    "stream %s frame %d: ego poses (%s) unreliable; %s",
                    state.name,
                    pose.header.frame,
                    self.config.ego,
                    "constant-velocity ego motion until they recover"
                    if self.config.mode == "default"
                    else "no compensation",
                )
        if not pose.valid:
            self.node.extra["unreliable_poses"] = self.node.extra.get("unreliable_poses", 0) + 1
        if self.config.mode == "default":
            return state.ego_chain(pose.matrix, pose.valid)
        return pose.matrix if pose.valid else None

    def track(self, state: StreamState, dets: codecs.Detections, pose: codecs.EgoPose | None) -> None:
        matrix = self.ego_matrix(state, pose)
        if state.tracker is None:
            body = pose.body_from_ego if pose is not None else None
            back = pose.ego_from_body if pose is not None else None
            state.tracker = StreamTracker(
                self.configs,
                extra_dim=EXTRA_DIM,
                reference_body_from_ego=body,
                first_id=self.first_id,
                reference_ego_from_body=back,
            )
        per_category = split_by_class(dets, self.categories)
        ignored = len(dets.classes) - sum(len(d) for d in per_category.values())
        if ignored:
            self.node.extra["ignored_detections"] = self.node.extra.get("ignored_detections", 0) + ignored
        outputs = state.tracker.update(per_category, matrix)
        state.frames_tracked += 1
        h = dets.header
        if state.announce_previous is not None:
            self.announce_source(state, h.frame, h.stamp_ns)
        state.last_tracked = h.frame
        tracks = tracks_message(
            self.node.header(codecs.Tracks, h.stream, h.frame, h.stamp_ns), outputs, self.categories
        )
        self.node.publish(bus.tracks_key(h.stream), tracks)

    def end_stream(self, state: StreamState, eos: codecs.EndOfStream) -> None:
        """The upstream ends its streams in the order of `eos.streams`: this end also ends the
        streams before it whose own end we missed (e.g. while we were restarted)."""
        self.process_ready(state, flush=True)
        state.ended = True
        stream = eos.header.stream
        if eos.frames > state.frames_tracked:  # frames published while we were not there
            missed = eos.frames - state.frames_tracked
            self.node.extra["frames_missed"] = self.node.extra.get("frames_missed", 0) + missed
            log.warning("stream %s: %d of its %d frames were never received", stream, missed, eos.frames)
        self.expected_streams = set(eos.streams)
        for earlier in eos.streams[: eos.streams.index(stream)] if stream in eos.streams else []:
            if earlier not in self.streams or not self.streams[earlier].ended:
                log.warning("stream %s: its end of stream never arrived; ended by the end of %s", earlier, stream)
                self.streams.setdefault(earlier, StreamState(earlier)).ended = True
        self.node.publish(
            bus.eos_key(stream, self.node.name),
            codecs.EndOfStream(
                self.node.header(codecs.EndOfStream, stream, -1), frames=eos.frames, streams=eos.streams
            ),
        )
        log.info(
            "stream %s ended (%d frames upstream, %d tracks messages published so far)",
            stream,
            eos.frames,
            self.node.published.get(codecs.Tracks.SCHEMA, 0),
        )


def warm_up(configs: list[TrackerConfig]) -> None:
    """Run the core once on made-up frames, so its compiled geometry is loaded before the first
    real frame (which would otherwise wait for it)."""
    boxes = np.array(
        [
            [10.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0],
            [10.5, 0.2, 0.0, 4.0, 1.8, 1.5, 0.1],
            [30.0, 5.0, 0.0, 1.0, 0.6, 1.7, 1.0],
        ]
    )
    tracker = StreamTracker(configs, extra_dim=EXTRA_DIM)
    for shift in range(4):
        dets = FrameDetections(boxes + [0.3 * shift, 0, 0, 0, 0, 0, 0], np.ones(3), np.zeros((3, EXTRA_DIM)))
        tracker.update({c.category: dets for c in configs}, None)


def run(config: TrackerNodeConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint, announce=False)
    try:
        tracker = TrackerNode(config, node)
        tracker.subscribe()
        warm_up(tracker.configs)
        gc.freeze()  # the imported modules' objects never need collecting: keeps GC pauses off the frame path
        node.announce()
        log.info(
            "tracking %s (%s mode, ego %s) from detections/%s; ids from %d",
            ", ".join(tracker.categories),
            config.mode,
            config.ego,
            config.detector,
            tracker.first_id,
        )
        while not tracker.done():
            received = node.receive(timeout=1.0)
            if received is not None:
                tracker.handle(received.message, received.key)
        log.info(
            "all %d stream(s) ended; %d tracks messages published",
            len(tracker.expected_streams),
            node.published.get(codecs.Tracks.SCHEMA, 0),
        )
    finally:
        node.close()
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = TrackerNodeConfig()
    p.add_argument(
        "--detector", default=d.detector, help=f"detection source to track at the start (default: {d.detector})"
    )
    p.add_argument("--categories", default=d.categories, help=f"comma-separated (default: {d.categories})")
    p.add_argument("--mode", default=d.mode, choices=["default", "reference"], help="tracker mode (default: default)")
    p.add_argument("--ego", default=d.ego, help="pose source for ego-motion compensation, or none (default: none)")
    p.add_argument("--eos-from", default=d.eos_from, help=f"node whose end-of-stream ends ours (default: {d.eos_from})")
    bus.add_node_arguments(p, d.name, d.endpoint)


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("tracker", __doc__, add_arguments, lambda args: run(TrackerNodeConfig(**vars(args))), argv)
