"""Offline tracking of KITTI-layout sequences: load a sequence's detections (and poses), run the
tracker core frame by frame, and format the KITTI tracking result rows. Used by `mot3d track`
and `mot3d bench track`."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from nodes.tracker.core import FrameDetections, StreamTracker, TrackerConfig, TrackSet
from pipeline.errors import InputError
from pipeline.formats import kitti
from pipeline.formats.dataset import KittiLayout

EGO_SOURCES = ("none", "orbslam3")


@dataclass
class SequenceInput:
    seq: str
    n_frames: int
    frames: list[dict[str, FrameDetections]]
    ego_poses: np.ndarray | None  # (n_frames, 4, 4) ego_0 <- ego_k
    body_from_ego: np.ndarray | None  # AB3DMOT's IMU frame, for the reference mode


@dataclass
class SequenceOutput:
    seq: str
    text: str
    n_rows: int
    n_tracks: int
    seconds: float  # tracking loop only


def load_sequence(layout: KittiLayout, seq: str, detector: str, categories: list[str], ego: str, n_frames: int) -> SequenceInput:
    if ego not in EGO_SOURCES:
        raise InputError(f"unknown ego source '{ego}' (known: {', '.join(EGO_SOURCES)})")
    per_category = {}
    for category in categories:
        path = layout.detection_path(detector, category, seq)
        if not path.is_file():
            raise InputError(f"no detections for {category} (expected {path})", str(path))
        per_category[category] = kitti.detection_frames(kitti.read_detections(path), n_frames)
    frames = [
        {c: FrameDetections(*per_category[c][f]) for c in categories}
        for f in range(n_frames)
    ]
    poses = body = None
    if ego != "none":
        pose_path = layout.pose_path(ego, seq)
        cam_poses = kitti.read_poses(pose_path)
        if len(cam_poses) < n_frames:
            raise InputError(f"{len(cam_poses)} poses for a sequence of {n_frames} frames", str(pose_path))
        poses = kitti.camera_poses_to_ego(cam_poses[:n_frames])
        body = kitti.reference_body_from_ego(kitti.read_calib(layout.calib_path(seq)))
    return SequenceInput(seq, n_frames, frames, poses, body)


def track_sequence(inp: SequenceInput, categories: list[str], mode: str, first_id: int = 1) -> tuple[list[dict[str, TrackSet]], float]:
    """Run the tracker on every frame; return per-frame outputs and the loop's seconds."""
    configs = [TrackerConfig.for_category(c, mode=mode) for c in categories]
    tracker = StreamTracker(configs, extra_dim=len(kitti.KITTI_EXTRA_COLUMNS), reference_body_from_ego=inp.body_from_ego, first_id=first_id)
    outputs = []
    start = time.perf_counter()
    for f in range(inp.n_frames):
        pose = None if inp.ego_poses is None else inp.ego_poses[f]
        outputs.append(tracker.update(inp.frames[f], pose))
    return outputs, time.perf_counter() - start


def format_results(outputs: list[dict[str, TrackSet]], categories: list[str]) -> tuple[str, int, int]:
    """KITTI result text of a sequence (per frame, categories in the given order); rows, ids."""
    parts = [(f, c, per_cat[c]) for f, per_cat in enumerate(outputs) for c in categories if len(per_cat[c])]
    if not parts:
        return "", 0, 0
    frames = np.concatenate([np.full(len(ts), f) for f, _, ts in parts])
    types = [c for _, c, ts in parts for _ in range(len(ts))]
    ids = np.concatenate([ts.ids for *_, ts in parts])
    boxes = np.concatenate([ts.boxes for *_, ts in parts])
    extras = np.concatenate([ts.extras for *_, ts in parts])
    scores = np.concatenate([ts.scores for *_, ts in parts])
    hwl, xyz, ry = kitti.ego_to_kitti_boxes(boxes)
    text = kitti.format_tracking_rows(frames, ids, types, extras[:, 0], extras[:, 1:5], hwl, xyz, ry, scores)
    return text, len(ids), len(np.unique(ids))
