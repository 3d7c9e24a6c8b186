"""ego_motion: LiDAR odometry (nodes/ego_motion/core.py: KISS-ICP + reliability checks) over the bus.

Subscribes to mot/*/points and publishes one pose per scan on mot/<stream>/pose/<source>
(default source `kiss-icp`): world <- ego, world being the ego frame at the stream's first
frame. KISS-ICP estimates the motion of the LiDAR; a scan carrying `ego_from_sensor` X (the
boxes' frame <- LiDAR) gets its pose converted to the boxes' frame, X T X^-1, here and nowhere
else, so every pose source on mot/<s>/pose/* is in the same frame as the boxes. `valid` is
false when the core marks the pose unreliable (degenerate geometry, a jump from the
constant-velocity prediction, too few points), `quality` is the core's translation
observability (0..1). Scans without per-point times get them from the azimuth, as KITTI's
velodyne scans need. When the upstream node (--eos-from) ends a stream, the end is forwarded on
mot/<stream>/eos/<name> after the stream's last pose, so a tracker waiting for these poses
(`--ego kiss-icp --eos-from ego_motion`) sees every pose before the end; it exits once every
stream the upstream announced has ended.
"""

from __future__ import annotations

import logging
import statistics
import time
from dataclasses import dataclass

import numpy as np

from nodes.ego_motion.core import EgoMotionEstimator
from nodes.ego_motion.settings import EgoMotionConfig, EgoMotionNodeConfig
from pipeline import bus, codecs
from pipeline.formats.velodyne import azimuth_times

log = logging.getLogger("mot3d.ego_motion")


@dataclass
class StreamOdometry:
    estimator: EgoMotionEstimator
    last_frame: int = -1
    unreliable: int = 0
    was_reliable: bool = True


class EgoMotionNode(bus.NodeLogic):
    # a scan is registered on zenoh's thread as it arrives: no thread switch between the network and
    # the odometry (at the sensor's rate a scan's update ends before the next scan arrives)
    handle_on_arrival = True

    def __init__(self, config: EgoMotionNodeConfig, node: bus.BusNode):
        self.config = config
        self.node = node
        self.streams: dict[str, StreamOdometry] = {}
        self.ended: set[str] = set()
        self.expected_streams: set[str] | None = None
        self.latencies_ms: list[float] = []  # per scan, the core's update (health: last and median)

    def subscribe(self) -> None:
        self.node.subscribe("mot/*/points", codecs.PointCloud)
        self.node.subscribe(f"mot/*/eos/{self.config.eos_from}", codecs.EndOfStream)
        warm_up(self.config.core)  # before the node announces itself (bus.run_node)

    def done(self) -> bool:
        return self.expected_streams is not None and self.expected_streams <= self.ended

    def handle(self, received: bus.Received) -> None:
        message = received.message
        if isinstance(message, codecs.PointCloud):
            self.register(message)
        elif isinstance(message, codecs.EndOfStream):
            self.end_stream(message)

    def register(self, cloud: codecs.PointCloud) -> None:
        h = cloud.header
        state = self.streams.get(h.stream)
        if state is None:
            state = self.streams[h.stream] = StreamOdometry(EgoMotionEstimator(self.config.core))
        if h.frame <= state.last_frame:
            log.warning(
                "stream %s: scan of frame %d after frame %d ignored (odometry needs scans in order)",
                h.stream,
                h.frame,
                state.last_frame,
            )
            return
        state.last_frame = h.frame
        times = cloud.time if cloud.time is not None else azimuth_times(cloud.points)
        start = time.perf_counter()
        estimate = state.estimator.update(cloud.points, times)
        self.latencies_ms.append(1000.0 * (time.perf_counter() - start))
        self.node.extra["last_latency_ms"] = self.latencies_ms[-1]
        self.node.extra["median_latency_ms"] = statistics.median(self.latencies_ms)
        if not estimate.reliable:
            state.unreliable += 1
            self.node.count("unreliable_poses")
        if estimate.reliable != state.was_reliable:
            if estimate.reliable:
                log.info("stream %s frame %d: poses reliable again", h.stream, h.frame)
            else:
                log.warning("stream %s frame %d: pose unreliable: %s", h.stream, h.frame, estimate.reason)
            state.was_reliable = estimate.reliable
        matrix = in_ego_frame(estimate.pose, cloud.ego_from_sensor)
        pose = codecs.EgoPose(
            self.node.header(codecs.EgoPose, h.stream, h.frame, h.stamp_ns),
            matrix=matrix,
            valid=estimate.reliable,
            quality=float(min(max(estimate.observability, 0.0), 1.0)),
        )
        self.node.publish(bus.pose_key(h.stream, self.config.source), pose)

    def finish(self) -> None:
        published = self.node.published.get(codecs.EgoPose.SCHEMA, 0)
        log.info("all %d stream(s) ended; %d poses published", len(self.expected_streams), published)

    def end_stream(self, eos: codecs.EndOfStream) -> None:
        stream = eos.header.stream
        self.ended.add(stream)
        self.expected_streams = set(eos.streams)
        self.node.publish(
            bus.eos_key(stream, self.node.name),
            codecs.EndOfStream(
                self.node.header(codecs.EndOfStream, stream, -1), frames=eos.frames, streams=eos.streams
            ),
        )
        state = self.streams.get(stream)
        log.info(
            "stream %s ended: %d poses, %d unreliable",
            stream,
            state.last_frame + 1 if state else 0,
            state.unreliable if state else 0,
        )
        self.streams.pop(stream, None)


def in_ego_frame(sensor_pose: np.ndarray, ego_from_sensor: np.ndarray | None) -> np.ndarray:
    """A pose sensor_0 <- sensor_k as ego_0 <- ego_k, for a sensor rigidly mounted at ego <- sensor."""
    if ego_from_sensor is None:
        return sensor_pose
    return ego_from_sensor @ sensor_pose @ np.linalg.inv(ego_from_sensor)


def warm_up(config: EgoMotionConfig) -> None:
    """Register made-up scans (a walled yard, moved a little each time), so that the first real scans
    do not wait for what a process does once: loading the compiled deskew, KISS-ICP's first
    registration. In the pipeline the second scan of a run took 350 ms where the next ones took
    60-80: at 10 Hz five more scans queued behind it."""
    estimator, yard = EgoMotionEstimator(config), walled_yard()
    for shift in (0.0, 0.5, 1.0):
        cloud = yard + [shift, 0.0, 0.0]
        estimator.update(cloud, azimuth_times(cloud))


def walled_yard(size: float = 30.0, spacing: float = 0.5) -> np.ndarray:
    """Points (N, 3) on the ground and four 3 m walls of a square yard around the sensor."""
    side = np.arange(-size / 2, size / 2, spacing)
    ground = np.stack(np.meshgrid(side, side), -1).reshape(-1, 2)
    heights = np.arange(-1.5, 1.5, spacing)
    along, up = (a.reshape(-1) for a in np.meshgrid(side, heights))
    edge = np.full_like(along, size / 2)
    walls = [np.stack(c, 1) for c in ((edge, along, up), (-edge, along, up), (along, edge, up), (along, -edge, up))]
    return np.concatenate([np.column_stack([ground, np.full(len(ground), -1.7)]), *walls])


def run(config: EgoMotionNodeConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint, inbox_size=config.inbox, announce=False, trace=config.trace)
    log.info("estimating ego motion from mot/*/points, publishing mot/<stream>/pose/%s", config.source)
    return bus.run_node(node, EgoMotionNode(config, node))


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("ego_motion", __doc__, EgoMotionNodeConfig, run, argv)
