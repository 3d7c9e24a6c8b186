"""tracker: the AB3DMOT core (nodes/tracker/core.py) per stream and category, over the bus.

Subscribes to mot/*/detections/* (and mot/*/pose/<ego> with --ego; in the default mode poses
marked not valid are bridged by nodes/tracker/ego.py's EgoPoseChain, counted in the health
extra `unreliable_poses` and logged when they turn unreliable and recover), tracks the detections of
its active source (--detector at the start), runs one StreamTracker per stream and publishes
each frame's tracks of every category on mot/<stream>/tracks (categories in the configured
order, as `mot3d track` writes them). The source can be switched while running, with a query on
mot/@control/<name> (pipeline/control.py): the switch takes effect at the next frame, announced
by a mot3d.source_switch message on mot/<stream>/source/<name> (also sent at each stream's first
frame). The last frames of the other sources are kept so the switch needs no extra frame. A
request for a source that has published nothing is refused (and counted: `unknown_source`).
When the upstream node (--eos-from) ends a stream, the tracker ends it once it has tracked the
stream's every frame (or --end-timeout s after the end arrived, counting the frames it never
got in `frames_missed`), and forwards the end on mot/<stream>/eos/<name>; it exits once every
stream the replay announced (mot/*/start/*, or the ends' stream lists) has ended. With --streams
(key-expression chunks, default `*`) it tracks only the streams they select: several trackers
split a run's streams, each stream keeping its id and its tracks.

Restarts. After a frame, at most every --snapshot-period s, and at a stream's end it publishes the
stream's snapshot (nodes/tracker/snapshot.py) on mot/@state/<name>/<stream>, which the launcher's
store keeps (a snapshot after every frame cost the tracker a fifth of its time flat out). A
tracker the launcher restarted (MOT3D_RESTARTS > 0) restores its streams from them and takes the
frames after them from the publishers' caches (pipeline/bus.py, recovery): ids and boxes continue
as if it had never stopped; a frame it tracked again is published again, identical. A stream it cannot continue
(no snapshot, and its first frame no longer cached) starts its ids at 1 + restarts * 1,000,000,
so ids stay unique per stream, and its lost frames are counted.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from nodes.tracker import snapshot
from nodes.tracker.core import FrameDetections, StreamTracker, TrackerConfig
from nodes.tracker.ego import EgoPoseChain
from nodes.tracker.frames import EXTRA_DIM, track_frame
from nodes.tracker.settings import TrackerNodeConfig
from pipeline import bus, codecs, control, roles
from pipeline.formats.dataset import parse_categories
from pipeline.state_store import fetch_states, state_key
from pipeline.watch import InputWatch

log = logging.getLogger("mot3d.tracker")
IDS_PER_RESTART = 1_000_000
OTHER_SOURCE_FRAMES = 16  # frames kept per inactive detection source, for a switch to start from
SLOW_WARM_UP_S = 5.0  # a warm-up longer than this compiled the kernels (loading them from the cache takes ~0.5 s)


@dataclass
class TrackedStream:
    """The tracker's state of one stream."""

    name: str
    tracker: StreamTracker | None = None
    pending: dict[int, codecs.Detections] = field(default_factory=dict)  # by frame, waiting for their pose
    poses: dict[int, codecs.EgoPose] = field(default_factory=dict)  # by frame, not used yet
    ended: bool = False
    frames_tracked: int = 0
    source: str = ""  # active detection source
    other_sources: dict[str, dict[int, codecs.Detections]] = field(
        default_factory=dict
    )  # the last frames of each other source
    next_source: str | None = None  # requested, applied at the next frame
    announce_previous: str | None = ""  # not None: announce the source (switched from this) with the next tracks
    last_tracked: int = -1
    ego_chain: EgoPoseChain = field(default_factory=EgoPoseChain)  # default mode: trusted ego motion only
    poses_reliable: bool = True  # whether the last pose was valid (to log when that changes)
    end: codecs.EndOfStream | None = None  # the upstream's end, once it arrived
    end_arrived: float = 0.0  # when (monotonic)
    snapshot_due: float = 0.0  # when (monotonic) the next frame's snapshot is due


class SnapshotStore:
    """Where the tracker's snapshots go and come from: mot/@state/<tracker>/<stream> on the bus
    (kept by the launcher's store, pipeline/state_store.py)."""

    def __init__(self, session, tracker: str):
        self.session = session
        self.tracker = tracker
        self._publishers: dict = {}  # stream -> zenoh publisher

    def put(self, stream: str, payload: bytes) -> None:
        publisher = self._publishers.get(stream)
        if publisher is None:
            publisher = self._publishers[stream] = self.session.declare_publisher(
                state_key(self.tracker, stream), **bus.delivery_options(True)
            )
        publisher.put(payload)

    def fetch(self) -> dict[str, bytes]:
        return fetch_states(self.session, self.tracker)


class TrackerNode(bus.NodeLogic):
    handle_on_arrival = True  # a frame is tracked on zenoh's thread as it arrives: no thread switch on its way

    def __init__(self, config: TrackerNodeConfig, node: bus.BusNode, snapshots: SnapshotStore | None = None):
        """`snapshots`: where to keep the streams' state for a restart (None: nowhere)."""
        self.config = config
        self.node = node
        self.categories = parse_categories(config.categories)
        self.configs = [
            TrackerConfig.for_category(c, mode=config.mode, compensated=config.ego != "none") for c in self.categories
        ]
        self.streams: dict[str, TrackedStream] = {}
        self.expected_streams: set[str] | None = None
        self.first_id = 1 + node.restarts * IDS_PER_RESTART
        self.default_source = config.detector
        self._requests: list[control.SwitchRequest] = []
        self._requests_lock = threading.Lock()
        self.snapshots = snapshots
        self.last_detections: tuple[str, codecs.Detections] | None = None  # (key, message), for track_scratch
        self._scratch_tracker: StreamTracker | None = None  # track_scratch's
        self._scratch_payload: tuple[codecs.Detections, bytes] | None = None  # the message it re-encoded last
        self.input_watch: InputWatch | None = None  # from the end of subscribe() on (a restarted
        # tracker handles the cached frames while it subscribes)

    def subscribe(self) -> None:
        if self.node.restarts and self.snapshots is not None:
            self.restore()
        for streams in roles.names(self.config.streams):  # the keys of roles.tracker, per stream selector
            self.node.subscribe(bus.start_key(streams, "*"), codecs.StreamStart)
            self.node.subscribe(bus.detections_key(streams, "*"), codecs.Detections)
            if self.config.ego != "none":
                self.node.subscribe(bus.pose_key(streams, self.config.ego), codecs.EgoPose)
            self.node.subscribe(bus.eos_key(streams, self.config.eos_from), codecs.EndOfStream)
        self._control = self.node.session.declare_queryable(control.control_key(self.node.name), self.on_control)
        self.input_watch = InputWatch(
            self.node, codecs.Detections.SCHEMA, [self.config.eos_from], self.config.input_timeout
        )
        started = time.monotonic()
        warm_up(self.configs)
        if (took := time.monotonic() - started) > SLOW_WARM_UP_S:
            log.warning(
                "warm-up took %.0f s: numba compiled the kernels (its cache was missing or stale; "
                "`mot3d compile` does this once, before any node starts)",
                took,
            )
        if self.config.keep_warm_ms > 0:
            self.node.keep_warm(self.track_scratch, self.config.keep_warm_ms / 1e3)
        log.info("ids from %d", self.first_id)

    def done(self) -> bool:
        return self.expected_streams is not None and all(
            s in self.streams and self.streams[s].ended for s in self.expected_streams
        )

    def restore(self) -> None:
        """Continue every stream the store has a snapshot of (a restarted tracker)."""
        for stream, payload in sorted(self.snapshots.fetch().items()):
            try:
                fields = snapshot.decode(payload, self.configs, EXTRA_DIM)
            except snapshot.SnapshotError as exc:
                log.warning("stream %s: snapshot not restored: %s", stream, exc)
                continue
            self.streams[stream] = TrackedStream(**fields)
            self.node.count("streams_restored")
            log.info("stream %s: restored after frame %d", stream, fields["last_tracked"])

    def save(self, state: TrackedStream) -> None:
        """Publish the stream's snapshot (after its tracks: a snapshot in the store means the
        tracks before it went out)."""
        if self.snapshots is not None:
            state.snapshot_due = time.monotonic() + self.config.snapshot_period
            self.snapshots.put(state.name, snapshot.encode(state, self.configs, EXTRA_DIM))

    def tick(self) -> None:
        if self.input_watch is not None:
            self.input_watch.check()
        self.apply_requests()
        now = time.monotonic()
        for state in list(self.streams.values()):
            if state.end is not None and not state.ended and now - state.end_arrived > self.config.end_timeout:
                self.end_stream(state, timed_out=True)

    def finish(self) -> None:
        if self.input_watch is not None:
            self.input_watch.close()
        log.info(
            "all %d stream(s) ended; %d tracks messages published",
            len(self.expected_streams),
            self.node.published.get(codecs.Tracks.SCHEMA, 0),
        )

    def on_control(self, query) -> None:
        """A switch request (zenoh thread): queued for the main loop, answered at once. Refused
        when the source has published nothing (on the stream asked for)."""
        try:
            request = control.SwitchRequest.parse(query.payload.to_bytes() if query.payload is not None else b"")
        except ValueError as exc:
            query.reply_err(str(exc))
            return
        stream = request.stream or "*"
        suffix = f"/detections/{request.detector}"
        if not any(k.endswith(suffix) and (stream == "*" or k.split("/")[1] == stream) for k in self.node.keys_seen):
            reason = f"detection source {request.detector!r} has published nothing" + (
                f" on stream {request.stream}" if request.stream else ""
            )
            self.node.reject("unknown_source", f"refused a switch request: {reason}")
            query.reply_err(reason)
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

    def switch_source(self, state: TrackedStream) -> None:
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

    def ours(self, streams: list[str]) -> set[str]:
        """The streams of a run's list that this tracker's --streams select (a shard tracks its own)."""
        return {s for s in streams if roles.selects(self.config.streams, s)}

    def track_scratch(self) -> bool:
        """Keep-warm (--keep-warm-ms, bus.BusNode.keep_warm): the last detections received, encoded,
        decoded, checked and tracked again on a scratch tracker, and their tracks encoded: the
        path of a frame, with none of the node's state (streams, ids, counters) touched."""
        last = self.last_detections
        if last is None:
            return False
        key, message = last
        if self._scratch_tracker is None:
            self._scratch_tracker = StreamTracker(self.configs, extra_dim=EXTRA_DIM)
        if self._scratch_payload is None or self._scratch_payload[0] is not message:
            self._scratch_payload = (message, codecs.encode(message))
        dets = codecs.decode(codecs.Detections, self._scratch_payload[1])
        self.node.guard.check_content(key, dets)
        time.sleep(0)  # an arriving message may take the interpreter here (bus.BusNode.keep_warm)
        tracks, _ = track_frame(self._scratch_tracker, dets, dets.header)
        time.sleep(0)
        codecs.encode(tracks)
        return True

    def handle(self, received: bus.Received) -> None:
        message, key = received.message, received.key
        if isinstance(message, codecs.Detections):
            self.last_detections = (key, message)  # for track_scratch
        if isinstance(message, codecs.StreamStart):
            self.expected_streams = self.ours(message.streams)
            self.declare_outputs(message.header.stream)
            return
        stream = message.header.stream
        state = self.streams.get(stream)
        if state is None:
            state = self.streams[stream] = TrackedStream(stream, source=self.default_source)
        self.apply_requests()
        if state.next_source is not None:
            self.switch_source(state)
        if state.ended:
            return  # a stream restored as ended: what the caches replay of it is already done
        if isinstance(message, codecs.Detections):
            source = key.rsplit("/", 1)[1]
            if source != state.source:
                self.keep_other(state, source, message)
                return
            if message.header.frame <= state.last_tracked:  # a switched-to source lagging behind, or a replay
                self.node.count("frames_already_tracked" if self.node.restarts else "late_detections")
                return
            state.pending[message.header.frame] = message
        elif isinstance(message, codecs.EgoPose):
            if message.header.frame <= state.last_tracked:
                return
            state.poses[message.header.frame] = message
        elif isinstance(message, codecs.EndOfStream):
            state.end, state.end_arrived = message, time.monotonic()
            self.expected_streams = self.ours(message.streams)
            self.process_ready(state, flush=True)
        self.process_ready(state)
        if state.end is not None and state.last_tracked >= state.end.frames - 1:
            self.end_stream(state)

    def declare_outputs(self, stream: str) -> None:
        """The publishers of an announced stream's tracks and source, declared before its first
        frame, whose path they were on (bus.BusNode.declare_publisher)."""
        self.node.declare_publisher(bus.tracks_key(stream), codecs.Tracks)
        self.node.declare_publisher(control.source_key(stream, self.node.name), control.SourceSwitch)

    def process_ready(self, state: TrackedStream, flush: bool = False) -> None:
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

    def keep_other(self, state: TrackedStream, source: str, message: codecs.Detections) -> None:
        frames = state.other_sources.setdefault(source, {})
        frames[message.header.frame] = message
        for frame in sorted(frames)[:-OTHER_SOURCE_FRAMES]:
            del frames[frame]

    def announce_source(self, state: TrackedStream, frame: int, stamp_ns: int) -> None:
        message = control.SourceSwitch(
            self.node.header(control.SourceSwitch, state.name, frame, stamp_ns),
            detector=state.source,
            previous=state.announce_previous,
        )
        self.node.publish(control.source_key(state.name, self.node.name), message)
        state.announce_previous = None

    def ego_matrix(self, state: TrackedStream, pose: codecs.EgoPose | None) -> np.ndarray | None:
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
            self.node.count("unreliable_poses")
        if self.config.mode == "default":
            return state.ego_chain(pose.matrix, pose.valid)
        return pose.matrix if pose.valid else None

    def track(self, state: TrackedStream, dets: codecs.Detections, pose: codecs.EgoPose | None) -> None:
        matrix = self.ego_matrix(state, pose)
        if state.tracker is None:
            body = pose.body_from_ego if pose is not None else None
            # a stream from its first frame gets the ids it would have had anyway; one we cannot
            # continue (its start is lost) gets ids no earlier process of ours handed out
            first_id = 1 if dets.header.frame == 0 else self.first_id
            if dets.header.frame > 0 and self.node.restarts:
                self.node.count("frames_missed", dets.header.frame)
                log.warning("stream %s: frames 0-%d lost; ids from %d", state.name, dets.header.frame - 1, first_id)
            back = pose.ego_from_body if pose is not None else None
            state.tracker = StreamTracker(
                self.configs,
                extra_dim=EXTRA_DIM,
                reference_body_from_ego=body,
                first_id=first_id,
                reference_ego_from_body=back,
            )
        h = dets.header
        tracks, ignored = track_frame(
            state.tracker, dets, self.node.header(codecs.Tracks, h.stream, h.frame, h.stamp_ns), matrix
        )
        if ignored:
            self.node.count("ignored_detections", ignored)
        state.frames_tracked += 1
        if state.announce_previous is not None:
            self.announce_source(state, h.frame, h.stamp_ns)
        state.last_tracked = h.frame
        self.node.publish(bus.tracks_key(h.stream), tracks)
        if time.monotonic() >= state.snapshot_due:
            self.save(state)

    def end_stream(self, state: TrackedStream, timed_out: bool = False) -> None:
        """End a stream whose upstream end arrived: once its every frame was tracked, or after
        --end-timeout s (the frames never received are counted). The upstream ends its streams in
        the order of `eos.streams`: this end also ends the streams before it whose own end we
        missed."""
        eos = state.end
        state.ended = True
        stream = eos.header.stream
        if timed_out:
            missed = eos.frames - 1 - state.last_tracked
            self.node.count("frames_missed", missed)
            self.node.count("end_timeouts")
            log.warning(
                "stream %s: %d of its %d frames were never received (frames %d-%d, waited %.0f s after its end)",
                stream,
                missed,
                eos.frames,
                state.last_tracked + 1,
                eos.frames - 1,
                self.config.end_timeout,
            )
        ours = [s for s in eos.streams if roles.selects(self.config.streams, s)]  # a shard ends its own streams
        for earlier in ours[: ours.index(stream)] if stream in ours else []:
            if earlier not in self.streams or self.streams[earlier].end is None:
                log.warning("stream %s: its end of stream never arrived; ended by the end of %s", earlier, stream)
                self.streams.setdefault(earlier, TrackedStream(earlier)).ended = True
        self.node.publish(
            bus.eos_key(stream, self.node.name),
            codecs.EndOfStream(
                self.node.header(codecs.EndOfStream, stream, -1), frames=eos.frames, streams=eos.streams
            ),
        )
        self.save(state)
        log.info(
            "stream %s ended (%d frames upstream, %d tracks messages published so far)",
            stream,
            eos.frames,
            self.node.published.get(codecs.Tracks.SCHEMA, 0),
        )


def warm_up(configs: list[TrackerConfig]) -> None:
    """Run the core once on made-up frames, so its compiled steps are loaded before the first real
    frame (which would otherwise wait for them): with several tracks per category, then one, then
    none; with an ego pose."""
    boxes = np.array(
        [
            [10.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0],
            [10.5, 0.2, 0.0, 4.0, 1.8, 1.5, 0.1],
            [30.0, 5.0, 0.0, 1.0, 0.6, 1.7, 1.0],
        ]
    )
    category = np.arange(len(configs))
    for rows in (3, 1):
        tracker = StreamTracker(configs, extra_dim=EXTRA_DIM)
        for shift in range(4):
            moved = np.tile(boxes[:rows] + [0.3 * shift, 0, 0, 0, 0, 0, 0], (len(configs), 1))
            dets = FrameDetections(moved, np.ones(len(moved)), np.zeros((len(moved), EXTRA_DIM)))
            tracker.update_rows(dets, np.repeat(category, rows), np.eye(4))
        tracker.update_rows(FrameDetections.empty(EXTRA_DIM), category[:0], np.eye(4))


def run(config: TrackerNodeConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint, announce=False, trace=config.trace)
    log.info(
        "tracking %s (%s mode, ego %s) from detections/%s", config.categories, config.mode, config.ego, config.detector
    )
    return bus.run_node(node, TrackerNode(config, node, SnapshotStore(node.session, config.name)))


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("tracker", __doc__, TrackerNodeConfig, run, argv)
