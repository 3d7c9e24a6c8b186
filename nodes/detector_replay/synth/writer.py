"""Puts scene and sensor models together and writes a data set in the KITTI tracking layout
of `pipeline.formats.dataset` (label_02, calib, detections/<detector>_<Category>, poses_orbslam3,
seqmap.txt). Same seed and configuration -> byte-identical files."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from nodes.detector_replay.synth.detector import DetectorModel, DetectorModelConfig
from nodes.detector_replay.synth.labels import CameraLabeller, LabelModelConfig
from nodes.detector_replay.synth.poses import PoseSensorConfig, camera_poses
from nodes.detector_replay.synth.rig import Rig, RigConfig
from nodes.detector_replay.synth.scene import Scene, SceneConfig, build_scene
from pipeline.formats import kitti
from pipeline.formats.dataset import CATEGORIES, POSE_SOURCES

# independent random streams per model, so changing one model leaves the others' draws alone
_DETECTOR_STREAM, _POSE_STREAM = 2, 3


@dataclass(frozen=True)
class SynthConfig:
    frames: int = 400  # per sequence, at frame_rate (40 s: the bend, the crossing and the roundabout)
    frame_rate: float = 10.0  # Hz, KITTI's
    detector_name: str = "pointrcnn"  # detections/<detector_name>_<Category>/
    scene: SceneConfig = field(default_factory=SceneConfig)  # its duration is set from frames / frame_rate
    rig: RigConfig = field(default_factory=RigConfig)
    labels: LabelModelConfig = field(default_factory=LabelModelConfig)
    detector: DetectorModelConfig = field(default_factory=DetectorModelConfig)
    poses: PoseSensorConfig = field(default_factory=PoseSensorConfig)

    def frame_times(self) -> np.ndarray:
        return np.arange(self.frames) / self.frame_rate


@dataclass
class SequenceSummary:
    name: str
    seed: int
    frames: int
    labels: Counter  # label rows per type (DontCare included)
    tracks: Counter  # distinct labelled track ids per type
    detections: Counter  # detection rows per detector class
    seconds: float


@dataclass
class SyntheticSequence:
    scene: Scene
    rig: Rig
    files: dict  # path relative to the data set root -> text
    summary: SequenceSummary


def synthesize(config: SynthConfig, seed: int, name: str = "0000") -> SyntheticSequence:
    """One sequence: the scene for `seed`, sampled by the camera, detector and pose models."""
    start = time.perf_counter()
    if config.frames < 1:
        raise ValueError("a sequence needs at least one frame")
    times = config.frame_times()
    scene = build_scene(replace(config.scene, duration=float(times[-1])), seed)
    rig = Rig(config.rig)
    labeller = CameraLabeller(scene, rig, config.labels)
    detector = DetectorModel(scene, rig, config.frames, _rng(seed, _DETECTOR_STREAM), config.detector)
    world_from_lidar = scene.ego_pose(times)
    label_parts, detection_parts = [], {c: [] for c in config.detector.classes}
    for frame, t in enumerate(times):
        view = labeller.view(frame, float(t))
        label_parts.append(labeller.label_rows(view))
        for category, rows in detector.detect(view, world_from_lidar[frame]).items():
            detection_parts[category].append(rows)
    labels = _concatenate(label_parts)
    poses = camera_poses(world_from_lidar, rig.cam_from_lidar, _rng(seed, _POSE_STREAM), config.poses)
    files = {
        f"label_02/{name}.txt": kitti.format_label_rows(**labels),
        f"calib/{name}.txt": rig.calib_text(),
        f"{POSE_SOURCES['orbslam3']}/{name}.txt": kitti.format_poses(poses),
    }
    detections = Counter()
    for category in CATEGORIES:
        rows = _concatenate(detection_parts.get(category, []))
        files[f"detections/{config.detector_name}_{category}/{name}.txt"] = (
            kitti.format_detections(**rows) if rows else ""
        )
        detections[category] = len(rows["frame"]) if rows else 0
    tracks = Counter(str(t) for t, i in set(zip(labels["obj_type"], labels["track_id"])) if i >= 0)
    summary = SequenceSummary(
        name, seed, config.frames, Counter(labels["obj_type"].tolist()), tracks, detections, time.perf_counter() - start
    )
    return SyntheticSequence(scene, rig, files, summary)


def write_dataset(
    out_dir, config: SynthConfig = SynthConfig(), seed: int = 0, sequences: int = 1
) -> list[SequenceSummary]:
    """Write `sequences` sequences 0000, 0001, ... (seeds seed, seed + 1, ...) and seqmap.txt under out_dir."""
    root = Path(out_dir)
    summaries = []
    for i in range(sequences):
        sequence = synthesize(config, seed + i, f"{i:04d}")
        for relative, text in sequence.files.items():
            kitti.write_text_atomic(root / relative, text)
        summaries.append(sequence.summary)
    seqmap = "".join(f"{s.name} empty 000000 {s.frames:06d}\n" for s in summaries)
    kitti.write_text_atomic(root / "seqmap.txt", seqmap)
    return summaries


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, stream]))


def _concatenate(parts: list[dict]) -> dict:
    if not parts:
        return {}
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
