"""evaluator: the incremental KITTI 3D MOT evaluation (nodes/evaluator/engine.py) over the bus.

Subscribes to mot/*/groundtruth (from the replay), mot/*/tracks and the tracker's end of
stream (mot/*/eos/<tracks_from>; --tracks-from may name several trackers that split the streams),
plus the replay's end of stream (mot/*/eos/<eos_from>) as a fallback, and the streams'
announcements (mot/*/start/*: only announced streams are evaluated). Frame f of a stream is
evaluated once its ground truth is in and either its tracks arrived or the tracker has moved
past it (a later frame's tracks or its end of stream arrived). After the replay's end, the
evaluator waits for the trackers as long as one of them is on the bus (their liveliness tokens:
a slow, stopped or restarting tracker still delivers), and gives up on the missing tracks only
when they have all been gone for --end-timeout s or silent for --wait-timeout s; those frames
are evaluated without tracks, counted in `frames_without_tracks`, and the time-out in the health
extra `end_timeouts`. A frame whose ground truth never arrives (a later frame's did, or the
replay ended the stream) cannot be evaluated: it is skipped with a warning and counted in health
(`frames_without_groundtruth`) and it is not in `frames_evaluated` (frames actually evaluated).
Decided frames enter the engine in batches (before each metrics message, or every BATCH_FRAMES
frames, and when a stream is done), which costs a fraction per frame of one engine call each.
Running metrics go to mot/@metrics/<name> every --period seconds (less often when computing
them takes more than --metrics-duty of that: they cover every frame so far), the final ones
(final=true) once every stream has ended; then the node exits. A running metrics message is computed in
the last two frame intervals before it is due, at a time when its computation (8-27 ms of a
core over 387 frames, up to 50 ms on a slow host) ends before the next frame is due
(pipeline/cadence.py, `clear_for`, on the frames' stamps, which `StampClock` maps to this host's
clock: the stamping host's may be seconds off): computed as the next frame went
through the pipeline, it delayed that frame's delivery to the tracker by 3 ms at the median. A
computation given more than METRICS_PLACEABLE of a frame interval is given that much: it then
comes right after a frame's tracks, where the most time is left before the next one (a longer
one fits nowhere, and at --period it came with whatever message came next, often the ground
truth 20 ms before a frame). Restarted, it evaluates everything again from the publishers'
caches (pipeline/bus.py, recovery).

Per detection source: the tracker announces the source of each stream's tracks
(mot/<stream>/source/<tracks_from>, pipeline/control.py). Once a second source appears, the
evaluator also keeps one evaluation per source, over the frames tracked with it, and publishes
it with every metrics message on mot/@metrics/<name>/<source> (frames_evaluated counts that
source's frames), so the effect of a detector switch is visible.

Tracks are evaluated at the precision of a KITTI result file (each written value rounded as
"%f" does), so the streamed metrics equal `mot3d eval` of the result files `mot3d run` writes.
Tracks without 2D boxes (no bbox2d, or rows of -1 or 0, as such a file holds them) get the image
box of their 3D box, projected with the ground truth's `image_from_ego`, as `mot3d eval` projects
such rows with the sequence's calibration.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.engine import IncrementalEvaluator
from nodes.evaluator.objects import Objects
from nodes.evaluator.report import json_ready
from nodes.evaluator.settings import EvaluatorNodeConfig
from pipeline import bus, cadence, codecs, control, roles
from pipeline.formats import kitti
from pipeline.formats.dataset import parse_categories
from pipeline.liveliness import LivelinessWatch
from pipeline.watch import InputWatch

log = logging.getLogger("mot3d.evaluator")


@dataclass
class EvaluatedStream:
    """The evaluator's state of one stream."""

    name: str
    next_frame: int = 0
    groundtruth: dict[int, codecs.GroundTruth] = field(default_factory=dict)  # by frame
    groundtruth_up_to: int = -1  # newest frame with ground truth (it arrives in frame order)
    without_groundtruth: int = 0
    evaluated: int = 0  # frames given to the engine
    tracks: dict[int, codecs.Tracks] = field(default_factory=dict)  # by frame
    tracked_up_to: int = -1  # newest frame with tracks (frames before it without tracks never get any)
    frames: int | None = None  # from an end of stream
    tracker_ended: bool = False
    replay_ended_at: float | None = None
    without_tracks: int = 0
    done: bool = False
    sources: list[tuple[int, str]] = field(default_factory=list)  # (from frame, detection source), in frame order
    batch: list[tuple[int, codecs.GroundTruth, codecs.Tracks | None]] = field(
        default_factory=list
    )  # decided consecutive frames not in the engine yet
    stamp_clock: cadence.StampClock = field(default_factory=cadence.StampClock)  # its stamps on this host's clock

    def source_at(self, frame: int) -> tuple[int, str] | None:
        """(from frame, source) of the segment holding `frame`; None before any announcement."""
        current = None
        for start, source in self.sources:
            if start <= frame:
                current = (start, source)
        return current


BATCH_FRAMES = 256  # decided frames of a stream evaluated in one engine call at most
# after the inbox ran empty, the loop waits this long for more (bus.NodeLogic.coalesce_s). Flat out
# with the evaluator, 10 ms rather than 2: its CPU per frame 346 us against 368 and 1,980 frames/s
# against 1,856 (medians of 8 alternating pairs, lower or faster in 6 of them); 25 ms was no better.
# At 10 Hz it only delays when frames are evaluated, not where the metrics are placed (tick).
COALESCE_S = 0.010
TIMEOUT_CHECK_S = 0.1  # how often tick looks for streams whose tracks time out (they wait seconds)
FRAME_BURST_S = 0.005  # tracks stamped closer than this are one burst of the frames' cadence (flat out: no cadence)
METRICS_EARLY = 2  # frame intervals before they are due, running metrics may come when clear of the next frame
METRICS_MARGIN = 2.0  # times the last ones' duration they are given: it grows with the frames (8-27 ms)
METRICS_PLACEABLE = 0.8  # of a frame interval, the most they are given: met only right after a frame's tracks


def kitti_precision(values: np.ndarray) -> np.ndarray:
    """Values as a KITTI result file stores them ("%f", then parsed back), bit for bit.

    "%f" rounds the exact value to 6 decimals (half to even) and parsing gives the double nearest
    that decimal, which is k / 1e6 for its integer k (division is correctly rounded). k is
    rint(x * 1e6) unless the product's rounding error could cross a half-integer: those few
    values (and huge or non-finite ones) are formatted. 150x faster than formatting them all."""
    values = np.asarray(values, dtype=float)
    scaled = values * 1e6
    stored = np.rint(scaled) / 1e6
    from_half = np.abs(np.abs(scaled - np.floor(scaled)) - 0.5)
    unsure = ~((from_half > 2.0 * np.spacing(np.abs(scaled))) & (np.abs(scaled) < 2.0**52))
    if unsure.any():
        stored[unsure] = np.char.mod("%f", values[unsure]).astype(float)
    return stored


def result_objects(batch: list[tuple[int, codecs.GroundTruth, codecs.Tracks | None]]) -> Objects:
    """The tracks of a batch of (frame, ground truth, tracks) of one stream as result rows (the
    rows of a KITTI result file), sorted by frame; missing 2D boxes projected with the ground
    truth's camera (one per stream)."""
    tracked = [(f, t) for f, _, t in batch if t is not None and len(t.ids)]
    if not tracked:
        return Objects.of_frame(0, [], [], np.zeros((0, 4)), np.zeros((0, 7)), score=[])
    hwl, xyz, ry = kitti.ego_to_kitti_boxes(np.concatenate([t.boxes for _, t in tracked]))
    bbox2d = np.concatenate(
        [t.bbox2d if t.bbox2d is not None else np.full((len(t.ids), 4), kitti.NO_BBOX2D) for _, t in tracked]
    )
    scores = np.concatenate([t.scores for _, t in tracked])
    stored = kitti_precision(np.column_stack([hwl, xyz, ry, bbox2d, scores]))  # one formatting call
    boxes = kitti.kitti_to_ego_boxes(stored[:, 0:3], stored[:, 3:6], stored[:, 6])
    objects = Objects.of_frame(
        0,
        np.concatenate([t.ids for _, t in tracked]),
        [c for _, t in tracked for c in t.classes],
        stored[:, 7:11],
        boxes,
        score=stored[:, 11],
    )
    objects.frame = np.concatenate([np.full(len(t.ids), f, dtype=np.int64) for f, t in tracked])
    camera = next((gt for _, gt, _ in batch if gt.image_from_ego is not None), None)
    return objects if camera is None else objects.with_projected_bbox2d(camera.image_from_ego, camera.image_size)


def groundtruth_objects(batch: list[tuple[int, codecs.GroundTruth, codecs.Tracks | None]]) -> Objects:
    """The ground truth of a batch of (frame, ground truth, tracks), DontCare regions after each
    frame's objects, sorted by frame: every column joined over the batch at once, objects then
    regions, and put in frame order by one stable sort."""
    gts = [gt for _, gt, _ in batch]
    frames = np.array([f for f, _, _ in batch], dtype=np.int64)
    regions = np.concatenate([gt.dontcare_bbox2d for gt in gts])
    region_counts = [len(gt.dontcare_bbox2d) for gt in gts]
    m = len(regions)
    row_frames = np.concatenate([np.repeat(frames, [len(gt.ids) for gt in gts]), np.repeat(frames, region_counts)])
    order = np.argsort(row_frames, kind="stable")  # within a frame, its objects come first, as joined

    def column(field: str, region_rows: np.ndarray) -> np.ndarray:
        return np.concatenate([np.concatenate([getattr(gt, field) for gt in gts]), region_rows])[order]

    classes = np.array([c for gt in gts for c in gt.classes] + ["DontCare"] * m, dtype=object)[order]
    objects = Objects.of_frame(
        0,
        column("ids", np.full(m, -1)),
        classes,
        column("bbox2d", regions),
        column("boxes", np.zeros((m, 7))),
        truncated=column("truncation", np.zeros(m)),
        occluded=column("occlusion", np.zeros(m)),
    )
    objects.frame = row_frames[order]
    return objects


class EvaluatorNode(bus.NodeLogic):
    coalesce_s = COALESCE_S  # its output is the metrics every --period s: it takes messages in bursts

    def __init__(self, config: EvaluatorNodeConfig, node: bus.BusNode):
        self.config = config
        self.node = node
        self.eval_config = EvalConfig.from_mode(config.mode, config.iou, config.threshold)
        self.engine = IncrementalEvaluator(self.eval_config, [c.lower() for c in parse_categories(config.categories)])
        self.streams: dict[str, EvaluatedStream] = {}
        self.expected_streams: list[str] | None = None
        self.announced: list[str] = []  # the announced streams, in order: evaluated one after the other
        self.announced_names: frozenset[str] = frozenset()
        self.first_open = 0  # index in `announced` of the first stream not done (those before it are)
        self.finished = False
        self._next_metrics = time.monotonic() + config.period
        self.frame_cadence = cadence.ArrivalCadence(FRAME_BURST_S)  # of the tracks' stamps (local); its jobs: metrics
        self._next_timeout_check = 0.0  # tick's next look at the streams' time-outs
        self.first_source: str | None = None  # while every evaluated frame came from one source
        self.source_engines: dict[str, IncrementalEvaluator] = {}  # once a second source appeared
        self.source_frames: dict[str, dict[str, int]] = {}  # source -> stream -> frames evaluated
        self.source_without_tracks: dict[str, dict[str, int]] = {}
        self.receive_timeout = min(config.period, 0.25)
        self.trackers = roles.names(config.tracks_from)  # several when trackers split the streams
        self.alive = LivelinessWatch(node.session, self.trackers)  # the trackers' liveliness
        self.input_watch: InputWatch | None = None  # from subscribe() on
        self.tracker_heard = time.monotonic()  # when a tracker's last message arrived
        self.end_timeouts: dict[str, str] = {}  # stream -> why its missing tracks were given up

    def subscribe(self) -> None:
        self.node.subscribe("mot/*/start/*", codecs.StreamStart)
        self.node.subscribe("mot/*/groundtruth", codecs.GroundTruth)
        self.node.subscribe("mot/*/tracks", codecs.Tracks)
        for tracker in self.trackers:  # the keys of roles.evaluator
            self.node.subscribe(bus.eos_key("*", tracker), codecs.EndOfStream)
            self.node.subscribe(control.source_key("*", tracker), control.SourceSwitch)
        self.node.subscribe(bus.eos_key("*", self.config.eos_from), codecs.EndOfStream)
        self.input_watch = InputWatch(self.node, codecs.Tracks.SCHEMA, self.trackers, self.config.input_timeout)
        warm_up(self.eval_config, self.engine.categories)

    def stream(self, name: str) -> EvaluatedStream:
        if name not in self.streams:
            self.streams[name] = EvaluatedStream(name)
        return self.streams[name]

    def handle(self, received: bus.Received) -> None:
        message = received.message
        if isinstance(message, codecs.StreamStart):
            self.expected_streams = self.announced = list(message.streams)
            self.announced_names, self.first_open = frozenset(self.announced), 0
            return
        if message.header.source in self.trackers:
            self.tracker_heard = time.monotonic()
        state = self.stream(message.header.stream)
        frame = message.header.frame
        if isinstance(message, codecs.GroundTruth):
            state.groundtruth[frame] = message
            state.groundtruth_up_to = max(state.groundtruth_up_to, frame)
        elif isinstance(message, codecs.Tracks):
            self.frame_cadence.observe(state.stamp_clock.local(message.header.stamp_ns / 1e9, time.time()))
            if frame >= state.next_frame:
                state.tracks[frame] = message
                state.tracked_up_to = max(state.tracked_up_to, frame)
        elif isinstance(message, control.SourceSwitch):
            state.sources.append((frame, message.detector))
            state.sources.sort()
            state.stamp_clock = cadence.StampClock()  # the next stamps may be another host's clock
        elif isinstance(message, codecs.EndOfStream):
            state.frames = message.frames
            self.expected_streams = list(message.streams)
            if message.header.source in self.trackers:
                state.tracker_ended = True
            elif state.replay_ended_at is None:
                state.replay_ended_at = time.monotonic()
        self.advance_announced()  # a message decides frames of its own stream only (time-outs: tick)
        if state.name not in self.announced_names:
            self.advance(state)

    def advance_all(self) -> None:
        """Evaluate what is decided: the announced streams (`advance_announced`), then any stream
        not announced."""
        self.advance_announced()
        for state in self.streams.values():
            if state.name not in self.announced_names:
                self.advance(state)

    def advance_announced(self) -> None:
        """Evaluate the announced streams' decided frames one stream after the other, in their
        announced order (the order of the offline evaluation, so that its sums are added up in the
        same order however the tracks of two streams interleave, e.g. after a tracker restart),
        from the first one not done."""
        while self.first_open < len(self.announced):
            state = self.streams.get(self.announced[self.first_open])
            if state is None:
                return
            self.advance(state)
            if not state.done:
                return
            self.first_open += 1

    def advance(self, state: EvaluatedStream) -> None:
        """Evaluate the frames of `state` that are decided, in order."""
        while not state.done:
            f = state.next_frame
            if state.frames is not None and f >= state.frames:
                state.done = True
                self.evaluate_batch(state)  # into the engine before the next stream's frames
                log.info("stream %s evaluated: %d frames, %d without tracks", state.name, f, state.without_tracks)
                break
            gt = state.groundtruth.get(f)
            if gt is None and (state.groundtruth_up_to > f or state.replay_ended_at is not None):
                self.skip_without_groundtruth(state, f)
                continue
            tracks = state.tracks.pop(f, None)
            if gt is None or (tracks is None and not self.tracker_is_past(state, f)):
                if tracks is not None:
                    state.tracks[f] = tracks
                break
            if tracks is None:
                state.without_tracks += 1
            del state.groundtruth[f]
            state.batch.append((f, gt, tracks))
            state.next_frame = f + 1
            state.evaluated += 1
            if len(state.batch) >= BATCH_FRAMES:
                self.evaluate_batch(state)

    def evaluate_batch(self, state: EvaluatedStream) -> None:
        """Put the stream's decided frames into the engine: in one call, unless a detection
        source other than the first one is in play (then frame by frame, per source too). Called
        before every metrics message and every BATCH_FRAMES frames: the engine's cost per call
        is mostly fixed, so a batch costs a fraction per frame of frame-by-frame evaluation."""
        batch, state.batch = state.batch, []
        if not batch:
            return
        gt, results = groundtruth_objects(batch), result_objects(batch)
        if not self.per_source(state, batch):
            for f, _, tracks in batch:
                self.add_to_source(state, f, gt, results, tracks is None)  # counts only: no source engine
            self.engine.add_frames(state.name, batch[0][0], len(batch), gt, results)
            return
        for f, _, tracks in batch:
            frame_gt, frame_results = gt.select(gt.frame == f), results.select(results.frame == f)
            self.add_to_source(state, f, frame_gt, frame_results, tracks is None)
            self.engine.add_frame(state.name, f, frame_gt, frame_results)

    def evaluate_batches(self) -> None:
        """Every stream's decided frames into the engine: the announced streams in their order."""
        order = [self.streams[n] for n in self.announced if n in self.streams]
        for state in order + [s for s in self.streams.values() if s.name not in self.announced_names]:
            self.evaluate_batch(state)

    def per_source(self, state: EvaluatedStream, batch: list) -> bool:
        """Whether a frame of `batch` needs a per-source evaluation (a second source appeared)."""
        if self.source_engines:
            return True
        sources = {segment[1] for f, _, _ in batch if (segment := state.source_at(f)) is not None}
        first = self.first_source if self.first_source is not None else next(iter(sources), None)
        return bool(sources - {first})

    def skip_without_groundtruth(self, state: EvaluatedStream, frame: int) -> None:
        self.evaluate_batch(state)  # a batch is consecutive frames
        state.tracks.pop(frame, None)
        state.without_groundtruth += 1
        state.next_frame = frame + 1
        self.node.extra["frames_without_groundtruth"] = sum(s.without_groundtruth for s in self.streams.values())
        log.warning("stream %s frame %d: its ground truth never arrived; the frame is not evaluated", state.name, frame)

    def add_to_source(
        self, state: EvaluatedStream, frame: int, gt: Objects, results: Objects, without_tracks: bool
    ) -> None:
        """Evaluate the frame in its source's evaluation too (before the overall engine has it;
        `gt` and `results` are only read once there are per-source evaluations)."""
        segment = state.source_at(frame)
        if segment is None:
            return
        start, source = segment
        if self.first_source is None:
            self.first_source = source
        if source != self.first_source and not self.source_engines:
            # every frame so far came from the first source: its evaluation is the overall one
            self.source_engines[self.first_source] = copy.deepcopy(self.engine)
        if self.source_engines:
            engine = self.source_engines.get(source)
            if engine is None:
                engine = self.source_engines[source] = IncrementalEvaluator(
                    self.eval_config, list(self.engine.categories)
                )
            engine.add_frame(state.name if start == 0 else f"{state.name}@{start}", frame, gt, results)
        frames = self.source_frames.setdefault(source, {})
        frames[state.name] = frames.get(state.name, 0) + 1
        missing = self.source_without_tracks.setdefault(source, {})
        missing[state.name] = missing.get(state.name, 0) + int(without_tracks)

    def tracker_is_past(self, state: EvaluatedStream, frame: int) -> bool:
        """Will the tracker's tracks of `frame` never come? Yes once it moved past the frame or
        ended the stream; after the replay's end also when it left the bus --end-timeout s ago or
        said nothing for --wait-timeout s (recorded as the stream's end time-out)."""
        if state.tracked_up_to > frame or state.tracker_ended:
            return True
        if state.replay_ended_at is None:
            return False
        now = time.monotonic()
        gone = min(self.alive.gone_for(name) for name in self.trackers)  # 0 while one is on the bus
        silent = now - max(self.tracker_heard, state.replay_ended_at)
        if gone > self.config.end_timeout:
            reason = f"tracker(s) {self.config.tracks_from} gone from the bus for {gone:.0f} s"
        elif silent > self.config.wait_timeout:
            reason = f"tracker(s) {self.config.tracks_from} silent for {silent:.0f} s"
        else:
            return False
        if state.name not in self.end_timeouts:
            self.end_timeouts[state.name] = reason
            self.node.count("end_timeouts")
            log.warning(
                "stream %s: %s after the end of the replay; its missing tracks are given up", state.name, reason
            )
        return True

    def done(self) -> bool:
        return self.expected_streams is not None and all(
            s in self.streams and self.streams[s].done for s in self.expected_streams
        )

    def tick(self) -> None:
        """Periodic work: time-outs of streams whose tracker never ended (looked at every
        TIMEOUT_CHECK_S: `handle` has just advanced the streams a message concerns), and running
        metrics."""
        now = time.monotonic()
        if now >= self._next_timeout_check:
            self._next_timeout_check = now + TIMEOUT_CHECK_S
            if any(s.replay_ended_at is not None and not s.done for s in self.streams.values()):
                self.advance_all()
        if self.metrics_due(now, time.time()):
            self.publish_metrics(final=False)
        if self.input_watch is not None:
            self.input_watch.check()

    def metrics_due(self, now: float, wall: float) -> bool:
        """At --period s from the last metrics (`now`, monotonic), or up to METRICS_EARLY frame
        intervals earlier when their computation, given METRICS_MARGIN times the last ones'
        time but at most METRICS_PLACEABLE of an interval, ends before the next frame is due
        (`wall`: this host's wall clock, which the streams' StampClocks map the stamps to). Two
        intervals: one holds a frame's tracks, after which the next frame is furthest away."""
        if now >= self._next_metrics:
            return True
        interval = self.frame_cadence.expected_interval()
        if interval is None:
            return False
        early = now >= self._next_metrics - min(METRICS_EARLY * interval, self.config.period / 2)
        budget = min(METRICS_MARGIN * self.frame_cadence.job_s(), METRICS_PLACEABLE * interval)
        return early and self.frame_cadence.clear_for(wall, budget)

    def finish(self) -> None:
        self.alive.close()
        if self.input_watch is not None:
            self.input_watch.close()
        self.publish_metrics(final=True)
        log.info(
            "final metrics published: %d stream(s), %d frames, %d without tracks",
            len(self.streams),
            sum(s.next_frame for s in self.streams.values()),
            sum(s.without_tracks for s in self.streams.values()),
        )

    def publish_metrics(self, final: bool) -> None:
        start = time.monotonic()
        self.evaluate_batches()
        evaluation = self.engine.metrics()
        message = codecs.Metrics(
            header=self.node.header(codecs.Metrics, bus.RUN_STREAM, -1),
            final=final,
            iou=self.eval_config.iou,
            threshold=self.eval_config.min_overlap,
            frames_evaluated={s.name: s.evaluated for s in self.streams.values()},
            frames_without_tracks={s.name: s.without_tracks for s in self.streams.values()},
            classes=json_ready(evaluation),
        )
        self.node.publish(f"{bus.METRICS_PREFIX}/{self.node.name}", message, latest=True)  # late joiners see it
        for source, engine in self.source_engines.items():
            per_source = codecs.Metrics(
                header=self.node.header(codecs.Metrics, bus.RUN_STREAM, -1),
                final=final,
                iou=self.eval_config.iou,
                threshold=self.eval_config.min_overlap,
                frames_evaluated=dict(self.source_frames.get(source, {})),
                frames_without_tracks=dict(self.source_without_tracks.get(source, {})),
                classes=json_ready(engine.metrics()),
            )
            self.node.publish(f"{bus.METRICS_PREFIX}/{self.node.name}/{source}", per_source, latest=True)
        self.node.extra["frames_without_tracks"] = sum(s.without_tracks for s in self.streams.values())
        end = time.monotonic()
        self._next_metrics = end + self.metrics_period(end - start)
        self.frame_cadence.job_took(end - start)
        self.node.extra["metrics_s"] = round(end - start, 6)  # the last computation's, final included

    def metrics_period(self, took_s: float) -> float:
        """Seconds to the next running metrics after ones that took `took_s`: --period, or longer
        when they take more than --metrics-duty of it. They are computed over every frame so far,
        so their time grows with the streams (about 10 ms + 10-15 us per frame here: half a second
        after an hour at 10 Hz), and at a fixed period they would take a growing share of a core that the
        tracker and the hub share. The period in use is in the health extra `metrics_period_s`."""
        period = max(self.config.period, took_s / self.config.metrics_duty)
        if period > self.config.period and self.node.extra.get("metrics_period_s", 0.0) <= self.config.period:
            log.info(
                "running metrics every %.1f s instead of --period %.1f s: they take %.0f ms (at most %.0f%% of a core)",
                period,
                self.config.period,
                took_s * 1e3,
                self.config.metrics_duty * 100,
            )
        self.node.extra["metrics_period_s"] = round(period, 3)
        return period


def run(config: EvaluatorNodeConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint, inbox_size=config.inbox, announce=False, trace=config.trace)
    log.info(
        "evaluating %s (%s IoU %s, %s mode)", config.categories, config.iou, config.threshold or "default", config.mode
    )
    return bus.run_node(node, EvaluatorNode(config, node))


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("evaluator", __doc__, EvaluatorNodeConfig, run, argv)


def warm_up(config: EvalConfig, categories: list[str]) -> None:
    """One evaluation of two frames of one matched box per category, before the first frame: the
    first call of each compiled step loads numba (0.3-0.4 s) and the first metrics import the
    assignment solver (scipy, 0.1 s); in a flat-out run of the train split they would stall the
    first batch and the first metrics message by a fifth of the run's time."""
    evaluator = IncrementalEvaluator(config, categories)
    boxes = np.array([[10.0 + 6 * i, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0] for i in range(len(categories))])
    bbox2d = np.array([[100.0, 100.0, 200.0, 200.0]] * len(categories))
    ids, names = np.arange(len(categories)), [c.capitalize() for c in categories]
    for frame in range(2):
        gt = Objects.of_frame(frame, ids, names, bbox2d, boxes)
        evaluator.add_frame("warm-up", frame, gt, Objects.of_frame(frame, ids, names, bbox2d, boxes + 0.1, score=ids))
    evaluator.metrics()
