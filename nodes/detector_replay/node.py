"""detector_replay: publishes a KITTI-layout dataset frame by frame.

Per frame of each sequence (stream = sequence name), in this order: ground truth
(mot/<s>/groundtruth), the ego pose when a pose source is set (mot/<s>/pose/<source>), the
LiDAR scan when DIR/velodyne/<s>/ exists (mot/<s>/points, with its per-point times and the
calibration's ego <- velodyne extrinsic), and the detections of every
requested category (mot/<s>/detections/<detector>). After a sequence's last frame it publishes
its end (mot/<s>/eos/<node name>). Before the first frame it waits for the nodes named in
--wait-for, so nothing is published before they listen. With --rate 0 it goes as fast as the
slowest reliable subscriber lets it.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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


@dataclass
class ReplayConfig:
    data: str
    detector: str = "pointrcnn"
    categories: str = "Car,Pedestrian,Cyclist"
    seqs: str | None = None  # comma-separated; None = every sequence with labels
    poses: str = "none"  # pose source published on mot/<s>/pose/<source> ("none" or "orbslam3")
    rate: float = 0.0  # frames per second; 0 = as fast as the subscribers allow
    wait_for: str = ""  # comma-separated node names to wait for before publishing
    wait_timeout: float = 60.0
    linger_timeout: float = 300.0  # after the last frame, stay until the --wait-for nodes finished (at most this long)
    name: str = "detector_replay"
    endpoint: str = bus.DEFAULT_ENDPOINT


@dataclass
class SequenceFrames:
    """What the replay publishes for one sequence, split by frame."""

    seq: str
    n_frames: int
    detections: list[DetectionFrame]
    groundtruth: list  # per frame: GroundTruth fields
    poses: EgoPoses | None
    velodyne: Path | None
    ego_from_velo: np.ndarray | None  # the boxes' frame <- LiDAR, from the calibration


def load_frames(layout: KittiLayout, seq: str, config: ReplayConfig, n_frames: int) -> SequenceFrames:
    detections = read_detection_frames(layout, seq, config.detector, parse_categories(config.categories), n_frames)
    poses = read_ego_poses(layout, seq, config.poses, n_frames)
    velodyne = layout.velodyne_dir(seq) if layout.velodyne_dir(seq).is_dir() else None
    ego_from_velo = kitti.ego_from_velo(kitti.read_calib(layout.calib_path(seq))) if velodyne is not None else None
    return SequenceFrames(
        seq, n_frames, detections, groundtruth_frames(layout.label_path(seq), n_frames), poses, velodyne, ego_from_velo
    )


def groundtruth_frames(path: Path, n_frames: int) -> list[dict]:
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
            )
        )
    return out


class Replay:
    def __init__(self, config: ReplayConfig, node: bus.BusNode):
        self.config = config
        self.node = node

    def publish_sequence(self, frames: SequenceFrames, streams: list[str]) -> None:
        node, cfg, seq = self.node, self.config, frames.seq
        start = time.monotonic()
        for f in range(frames.n_frames):
            if cfg.rate > 0:
                delay = start + f / cfg.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            stamp = time.time_ns()
            node.publish(
                bus.groundtruth_key(seq),
                codecs.GroundTruth(node.header(codecs.GroundTruth, seq, f, stamp), **frames.groundtruth[f]),
            )
            if frames.poses is not None:
                pose = codecs.EgoPose(
                    node.header(codecs.EgoPose, seq, f, stamp),
                    matrix=frames.poses.matrices[f],
                    body_from_ego=frames.poses.body_from_ego,
                    ego_from_body=frames.poses.ego_from_body,
                )
                node.publish(bus.pose_key(seq, cfg.poses), pose)
            if frames.velodyne is not None:
                path = frames.velodyne / f"{f:06d}.bin"
                if path.is_file():
                    points, times = read_scan(path)
                    cloud = codecs.PointCloud(
                        node.header(codecs.PointCloud, seq, f, stamp, "velodyne"), points, times, frames.ego_from_velo
                    )
                    node.publish(bus.points_key(seq), cloud)
            dets = frames.detections[f]
            node.publish(
                bus.detections_key(seq, cfg.detector),
                codecs.Detections(
                    node.header(codecs.Detections, seq, f, stamp),
                    dets.boxes,
                    dets.scores,
                    dets.classes,
                    bbox2d=dets.bbox2d,
                    alpha=dets.alpha,
                    kitti_ry=dets.kitti_ry,
                ),
            )
            node.maybe_publish_health()
        node.publish(
            bus.eos_key(seq, node.name),
            codecs.EndOfStream(node.header(codecs.EndOfStream, seq, -1), frames=frames.n_frames, streams=streams),
        )
        seconds = time.monotonic() - start
        log.info(
            "published sequence %s: %d frames in %.2f s (%.0f frames/s)",
            seq,
            frames.n_frames,
            seconds,
            frames.n_frames / seconds if seconds > 0 else float("inf"),
        )


def run(config: ReplayConfig) -> int:
    layout = KittiLayout(config.data)
    seqs = layout.resolve_sequences(config.seqs)
    counts = layout.frame_counts()
    sequences = [load_frames(layout, s, config, counts.get(s) or layout.count_frames(s)) for s in seqs]
    node = bus.BusNode(config.name, config.endpoint)
    try:
        wait_for = [n for n in config.wait_for.split(",") if n]
        if wait_for:
            node.wait_for(wait_for, config.wait_timeout)
            log.info("nodes up: %s", ", ".join(wait_for))
        replay = Replay(config, node)
        for frames in sequences:
            replay.publish_sequence(frames, seqs)
        if wait_for and not node.wait_gone(wait_for, config.linger_timeout):
            log.warning(
                "nodes %s still running %.0f s after the end of the replay; leaving",
                ", ".join(wait_for),
                config.linger_timeout,
            )
    finally:
        node.close()
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = ReplayConfig(data="")
    p.add_argument("--data", required=True, help="KITTI-layout dataset folder")
    p.add_argument(
        "--detector",
        default=d.detector,
        help=f"detection set detections/<detector>_<Category>/ (default: {d.detector})",
    )
    p.add_argument("--categories", default=d.categories, help=f"comma-separated (default: {d.categories})")
    p.add_argument("--seqs", default=d.seqs, help="comma-separated sequences (default: all in label_02/)")
    p.add_argument(
        "--poses", default=d.poses, choices=["none", "orbslam3"], help="pose source to publish (default: none)"
    )
    p.add_argument("--rate", type=float, default=d.rate, help="frames per second; 0 = as fast as possible (default: 0)")
    p.add_argument(
        "--wait-for", default=d.wait_for, help="comma-separated node names to wait for before the first frame"
    )
    p.add_argument(
        "--wait-timeout", type=float, default=d.wait_timeout, help=f"seconds (default: {d.wait_timeout:.0f})"
    )
    p.add_argument(
        "--linger-timeout",
        type=float,
        default=d.linger_timeout,
        help=f"seconds to wait, after the last frame, for the --wait-for nodes to finish (default: {d.linger_timeout:.0f})",
    )
    bus.add_node_arguments(p, d.name, d.endpoint)


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("detector_replay", __doc__, add_arguments, lambda args: run(ReplayConfig(**vars(args))), argv)
