"""detector_replay: publishes a KITTI-layout dataset frame by frame.

Per frame of each sequence (stream = sequence name): the ego pose when a pose source is set
(mot/<s>/pose/<source>), the LiDAR scan when DIR/velodyne/<s>/ exists (mot/<s>/points, with its per-point times and the
calibration's ego <- velodyne extrinsic), and the detections of every
requested category (mot/<s>/detections/<detector>, header.source <detector>; none with
--detector none, when an external detector publishes the detections), then its ground truth
(mot/<s>/groundtruth). After a sequence's last
frame it publishes its end (mot/<s>/eos/<node name>), and the next sequence's first frame comes
one period after that last frame (at --rate); with --interleave, frame f of every
sequence goes out together (concurrent streams: a fleet), the end-of-stream list then ordered by
length, the order the streams end in. Before the first frame it waits for the
nodes named in --wait-for, so nothing is published before they listen, and announces every
sequence (mot/<s>/start/<node name>: its frame count and the run's stream list), so consumers
reject frames beyond a stream's end, streams not of the run and false ends; after the last one it
stays until the --linger-for nodes (default: the --wait-for ones) have left. With --rate 0 it
goes as fast as the slowest reliable subscriber lets it. Ground truth carries the camera
projection of DIR/calib/<s>.txt when there is one (the evaluator projects tracks without 2D
boxes with it). A frame's messages are read and encoded before the frame's time (a scan is
complete when it is published); at that time only their header's stamp, the frame's publish time,
and sequence number are written into them (codecs.Prepared), and they go out in the order the
tracker needs them (pose, scan, detections). The ground truth, which only the evaluator takes,
follows 0.8 of a frame period later (GROUNDTRUTH_AFTER; at once with --rate 0), with the same
stamp: the evaluator decodes it while the pipeline is idle, not while the frame is being tracked.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nodes.detector_replay.settings import NO_DETECTOR, DetectorReplayConfig
from pipeline import bus, codecs
from pipeline.errors import InputError
from pipeline.formats import kitti
from pipeline.formats.dataset import (
    DetectionFrame,
    EgoPoses,
    KittiLayout,
    parse_categories,
    read_detection_frames,
    read_ego_poses,
)
from pipeline.formats.velodyne import read_scan

log = logging.getLogger("mot3d.detector_replay")
# A frame's ground truth goes out this many frame periods after its other messages, stamped like them:
# nothing waits for it in real time, and sent with them it made the evaluator decode it while the
# tracker worked on the frame, on the same two cores. Late in the period, after the frame's tracks
# (the LiDAR path's come 55-65 ms after the frame's time at 10 Hz, behind the ego_motion update)
# and before the next frame: at 0.8, with the evaluator, tracks p50 2.30-2.42 ms and LiDAR 9.2-9.6 ms
# over the update, against 2.78-2.95 and 10.5-11.2 ms at 0.5 (alternating runs).
GROUNDTRUTH_AFTER = 0.8


@dataclass
class SequenceFrames:
    """What the replay publishes for one sequence, split by frame."""

    seq: str
    n_frames: int
    detections: list[DetectionFrame] | None  # None: the replay publishes no detections
    groundtruth: list  # per frame: GroundTruth fields
    poses: EgoPoses | None
    velodyne: Path | None
    ego_from_velo: np.ndarray | None  # the boxes' frame <- LiDAR, from the calibration


@dataclass
class FrameAhead:
    """A frame's small messages, encoded before the replay's first frame (codecs.prepare): those
    that go before its scan (the pose), those after it (the detections), and its ground truth."""

    before_scan: list[tuple[str, codecs.Prepared]]
    after_scan: list[tuple[str, codecs.Prepared]]
    groundtruth: tuple[str, codecs.Prepared]


def load_frames(layout: KittiLayout, seq: str, config: DetectorReplayConfig, n_frames: int) -> SequenceFrames:
    categories = parse_categories(config.categories)
    detections = (
        None
        if config.detector == NO_DETECTOR
        else read_detection_frames(layout, seq, config.detector, categories, n_frames)
    )
    poses = read_ego_poses(layout, seq, config.poses, n_frames)
    velodyne = layout.velodyne_dir(seq) if layout.velodyne_dir(seq).is_dir() else None
    calib_path = layout.calib_path(seq)
    calib = kitti.read_calib(calib_path) if velodyne is not None or calib_path.is_file() else None
    ego_from_velo = kitti.ego_from_velo(calib) if velodyne is not None else None
    groundtruth = groundtruth_frames(layout.label_path(seq), n_frames, calib)
    return SequenceFrames(seq, n_frames, detections, groundtruth, poses, velodyne, ego_from_velo)


def groundtruth_frames(path: Path, n_frames: int, calib: kitti.Calib | None = None) -> list[dict]:
    """Per frame, the fields of its mot3d.groundtruth; with `calib`, the image projection that lets
    the evaluator give tracks without 2D boxes the image box of their 3D box."""
    table = kitti.read_tracking_file(path, results=False)
    beyond = table.frame >= n_frames
    if beyond.any():
        raise InputError(
            f"label frame {int(table.frame[beyond][0])} is beyond the sequence's {n_frames} frames",
            str(path),
            int(table.line[beyond][0]),
        )
    dontcare = table.obj_type == "DontCare"
    objects = table.select(~dontcare)
    boxes = kitti.kitti_to_ego_boxes(objects.hwl, objects.xyz, objects.ry)
    camera = {}
    if calib is not None:
        camera = dict(image_from_ego=kitti.image_from_ego(calib), image_size=np.array(kitti.KITTI_IMAGE_SIZE, float))
    out = []
    for f in range(n_frames):
        rows = objects.frame == f
        out.append(
            dict(
                ids=objects.track_id[rows],
                boxes=boxes[rows],
                classes=list(objects.obj_type[rows]),
                truncation=objects.truncated[rows],
                occlusion=objects.occluded[rows],
                alpha=objects.alpha[rows],
                bbox2d=objects.bbox2d[rows],
                dontcare_bbox2d=table.bbox2d[dontcare & (table.frame == f)],
                **camera,
            )
        )
    return out


class Replay(bus.NodeLogic):
    """Waits for the --wait-for nodes (before its own token and first health message), publishes one
    sequence per tick, then lingers until the --linger-for nodes (default: those) have left the bus
    (closing a session drops what a slow subscriber has not taken yet)."""

    receive_timeout = 0.0  # nothing is subscribed: ticks follow each other

    def __init__(self, config: DetectorReplayConfig, node: bus.BusNode, sequences: list[SequenceFrames]):
        self.config = config
        self.node = node
        self.sequences = sequences
        self.streams = [frames.seq for frames in sequences]
        if config.interleave:  # streams end in this order (shortest first): consumers rely on it
            self.streams = [f.seq for f in sorted(sequences, key=lambda f: f.n_frames)]
        self.wait_for = [n for n in config.wait_for.split(",") if n]
        self.linger_for = self.wait_for if config.linger_for is None else [n for n in config.linger_for.split(",") if n]
        self.published = 0  # sequences published so far
        self.ahead: dict[str, list[FrameAhead]] = {}  # per stream not published yet, its frames encoded (prepare_ahead)
        self.next_frame_at = 0.0  # (monotonic) when the next sequence's first frame is due: one period after the last's
        self.linger_until: float | None = None

    def subscribe(self) -> None:
        """Nothing to subscribe to: encode the frames' small messages while the consumers start,
        and wait for them, before anything (health included) is published."""
        self.prepare_ahead()
        if self.wait_for:
            self.node.wait_for(self.wait_for, self.config.wait_timeout, setting="--wait-timeout")
            log.info("nodes up: %s", ", ".join(self.wait_for))

    def announce_streams(self) -> None:
        """Before the first frame: every stream's frame count and the run's stream list (the one
        its ends of stream carry), so consumers can reject what does not belong to it. The first
        frame comes one period later, as a stream's first frame does after the one before: the
        consumers set the streams up (the tracker declares its publishers) before it."""
        for frames in self.sequences:
            start = codecs.StreamStart(
                self.node.header(codecs.StreamStart, frames.seq, -1), frames=frames.n_frames, streams=self.streams
            )
            self.node.publish(bus.start_key(frames.seq, self.node.name), start)
            self.declare_publishers(frames)
        if self.config.rate > 0:
            self.next_frame_at = time.monotonic() + 1.0 / self.config.rate

    def declare_publishers(self, frames: SequenceFrames) -> None:
        """The publishers of a stream's frame messages, declared with its announcement rather
        than with its first frame (bus.BusNode.declare_publisher)."""
        for cls, key in self.stream_keys(frames).items():
            self.node.declare_publisher(key, cls)

    def stream_keys(self, frames: SequenceFrames) -> dict[type, str]:
        """The key of each kind of message a stream's frames go out as (the kinds its data has)."""
        cfg, seq = self.config, frames.seq
        keys: dict[type, str] = {}
        if frames.poses is not None:
            keys[codecs.EgoPose] = bus.pose_key(seq, cfg.poses)
        if frames.velodyne is not None:
            keys[codecs.PointCloud] = bus.points_key(seq)
        if frames.detections is not None:
            keys[codecs.Detections] = bus.detections_key(seq, cfg.detector)
        keys[codecs.GroundTruth] = bus.groundtruth_key(seq)
        return keys

    def tick(self) -> None:
        if self.published == 0:
            self.announce_streams()
        if self.config.interleave and self.published < len(self.sequences):
            self.publish_interleaved()
            self.published = len(self.sequences)
            self.linger_until = time.monotonic() + self.config.linger_timeout
        elif self.published < len(self.sequences):
            self.publish_sequence(self.sequences[self.published], self.streams)
            self.published += 1
            self.linger_until = time.monotonic() + self.config.linger_timeout
        else:
            time.sleep(0.05)

    def done(self) -> bool:
        if self.published < len(self.sequences):
            return False
        if not self.linger_for or not set(self.linger_for) & self.node.alive_nodes():
            return True
        if time.monotonic() > self.linger_until:
            log.warning(
                "nodes %s still running %.0f s after the end of the replay; leaving",
                ", ".join(self.linger_for),
                self.config.linger_timeout,
            )
            return True
        return False

    def publish_sequence(self, frames: SequenceFrames, streams: list[str]) -> None:
        """The sequence's frames at --rate, the first one period after the previous sequence's
        last (its end of stream goes out between them), as a sensor's frames keep coming: its
        end's handling then no longer meets the next frame on its way."""
        start = max(time.monotonic(), self.next_frame_at)
        for f in range(frames.n_frames):
            self.publish_frames(start, f, [self.prepare_frame(frames, f)])
        self.ahead.pop(frames.seq, None)
        self.publish_end(frames, streams)
        if self.config.rate > 0:
            self.next_frame_at = start + frames.n_frames / self.config.rate
        seconds = time.monotonic() - start
        log.info(
            "published sequence %s: %d frames in %.2f s (%.0f frames/s)",
            frames.seq,
            frames.n_frames,
            seconds,
            frames.n_frames / seconds if seconds > 0 else float("inf"),
        )

    def publish_interleaved(self) -> None:
        """--interleave: frame f of every sequence at time f / rate; each sequence's end after its last frame."""
        start = time.monotonic()
        by_name = {frames.seq: frames for frames in self.sequences}
        for f in range(max(frames.n_frames for frames in self.sequences)):
            self.publish_frames(start, f, [self.prepare_frame(s, f) for s in self.sequences if f < s.n_frames])
            for seq in self.streams:
                if by_name[seq].n_frames == f + 1:
                    self.ahead.pop(seq, None)
                    self.publish_end(by_name[seq], self.streams)
        seconds = time.monotonic() - start
        log.info("published %d sequences interleaved in %.2f s", len(self.sequences), seconds)

    def publish_frames(self, start: float, f: int, prepared: list[tuple[list, tuple]]) -> None:
        """Frame f of some streams, prepared (`prepare_frame`): their sensor messages f periods
        after `start`, stamped then, their ground truth GROUNDTRUTH_AFTER periods later."""
        self.wait_until(start, f)
        stamp = time.time_ns()
        for sensor, _ in prepared:
            self.publish_messages(sensor, stamp)
        self.wait_until(start, f + GROUNDTRUTH_AFTER)
        self.publish_messages([groundtruth for _, groundtruth in prepared], stamp)

    def wait_until(self, start: float, frames: float) -> None:
        """Sleep until `frames` frame periods after `start` (monotonic; not at all with --rate 0)."""
        if self.config.rate > 0:
            delay = start + frames / self.config.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    @staticmethod
    def scan_of(frames: SequenceFrames, f: int) -> tuple[np.ndarray, np.ndarray] | None:
        if frames.velodyne is None:
            return None
        path = frames.velodyne / f"{f:06d}.bin"
        return read_scan(path) if path.is_file() else None

    def prepare_ahead(self) -> None:
        """Every stream's frames' small messages (pose, detections, ground truth), encoded before
        the first frame (`frame_ahead`; a scan is read and encoded at its frame, `prepare_frame`):
        frame by frame, this encoding took 34-39 us in one process, and the replay 72-131 us of CPU
        per frame flat out (21-34 now), on the two cores the tracker and the evaluator share
        (docs/latency.md). The train split's 4,100 frames take 0.14-0.16 s and 11 MB of payloads;
        a stream's go once it is published."""
        for frames in self.sequences:
            self.ahead[frames.seq] = [self.frame_ahead(frames, f) for f in range(frames.n_frames)]

    def frame_ahead(self, frames: SequenceFrames, f: int) -> FrameAhead:
        """Frame f's pose, detections and ground truth, encoded (only their stamp and sequence
        number are written when they are published)."""
        node, cfg, seq = self.node, self.config, frames.seq
        keys = self.stream_keys(frames)
        before_scan, after_scan = [], []
        if frames.poses is not None:
            pose = codecs.EgoPose(
                node.header(codecs.EgoPose, seq, f, 0),
                matrix=frames.poses.matrices[f],
                body_from_ego=frames.poses.body_from_ego,
                ego_from_body=frames.poses.ego_from_body,
            )
            before_scan.append((keys[codecs.EgoPose], codecs.prepare(pose)))
        if frames.detections is not None:
            dets = frames.detections[f]
            detections = codecs.Detections(
                node.header(codecs.Detections, seq, f, 0, source=cfg.detector),
                dets.boxes,
                dets.scores,
                dets.classes,
                bbox2d=dets.bbox2d,
                alpha=dets.alpha,
                kitti_ry=dets.kitti_ry,
            )
            after_scan.append((keys[codecs.Detections], codecs.prepare(detections)))
        groundtruth = codecs.GroundTruth(node.header(codecs.GroundTruth, seq, f, 0), **frames.groundtruth[f])
        return FrameAhead(before_scan, after_scan, (keys[codecs.GroundTruth], codecs.prepare(groundtruth)))

    def prepare_frame(
        self, frames: SequenceFrames, f: int
    ) -> tuple[list[tuple[str, codecs.Prepared]], tuple[str, codecs.Prepared]]:
        """Frame f's messages as (key, codecs.Prepared), before the frame's time: what the tracker
        waits for, in the order it needs them (pose, scan, detections), and the ground truth,
        which only the evaluator takes. The small ones were encoded ahead (a stream not in
        `sequences` has them encoded now); the scan is read and encoded now."""
        ahead = self.ahead[frames.seq][f] if frames.seq in self.ahead else self.frame_ahead(frames, f)
        scan = self.scan_of(frames, f)
        clouds = []
        if scan is not None:
            cloud = codecs.PointCloud(
                self.node.header(codecs.PointCloud, frames.seq, f, 0, "velodyne"), *scan, frames.ego_from_velo
            )
            clouds.append((self.stream_keys(frames)[codecs.PointCloud], codecs.prepare(cloud)))
        return ahead.before_scan + clouds + ahead.after_scan, ahead.groundtruth

    def publish_messages(self, messages: list[tuple[str, codecs.Prepared]], stamp: int) -> None:
        """Prepared messages, stamped `stamp` (their frame's publish time)."""
        for key, prepared in messages:
            self.node.publish_prepared(key, prepared, stamp)
        self.node.maybe_publish_health()

    def publish_end(self, frames: SequenceFrames, streams: list[str]) -> None:
        node = self.node
        node.publish(
            bus.eos_key(frames.seq, node.name),
            codecs.EndOfStream(
                node.header(codecs.EndOfStream, frames.seq, -1), frames=frames.n_frames, streams=streams
            ),
        )


def run(config: DetectorReplayConfig) -> int:
    layout = KittiLayout(config.data)
    counts = layout.frame_counts()
    sequences = [
        load_frames(layout, s, config, counts.get(s) or layout.count_frames(s))
        for s in layout.resolve_sequences(config.seqs)
    ]
    node = bus.BusNode(config.name, config.endpoint, announce=False, trace=config.trace)
    return bus.run_node(node, Replay(config, node, sequences))


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("detector_replay", __doc__, DetectorReplayConfig, run, argv)
