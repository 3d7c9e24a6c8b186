"""The KITTI-tracking folder layout mot3d reads and `mot3d synth` writes.

DIR/label_02/SSSS.txt                      ground truth (KITTI tracking labels)
DIR/calib/SSSS.txt                         calibration
DIR/detections/<detector>_<Category>/SSSS.txt   AB3DMOT-style detections
DIR/poses_orbslam3/SSSS.txt                per-frame camera poses (3x4 row-major)
DIR/velodyne/SSSS/NNNNNN.bin               LiDAR scans (optional)
DIR/reference/seqmap.train.txt or DIR/seqmap.txt   sequence list with frame counts (optional)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.formats import kitti
from pipeline.formats.text import read_text

CATEGORIES = ("Car", "Pedestrian", "Cyclist")
POSE_SOURCES = {"orbslam3": "poses_orbslam3"}
EGO_SOURCES = ("none", *POSE_SOURCES)  # what `--ego` may name for a data set's own poses


@dataclass(frozen=True)
class KittiLayout:
    root: Path

    def __init__(self, root) -> None:
        object.__setattr__(self, "root", Path(root))
        if not self.root.is_dir():
            raise InputError("dataset folder does not exist", str(self.root))

    def label_path(self, seq: str) -> Path:
        return self.root / "label_02" / f"{seq}.txt"

    def calib_path(self, seq: str) -> Path:
        return self.root / "calib" / f"{seq}.txt"

    def detection_path(self, detector: str, category: str, seq: str) -> Path:
        return self.root / "detections" / f"{detector}_{category}" / f"{seq}.txt"

    def pose_path(self, source: str, seq: str) -> Path:
        if source not in POSE_SOURCES:
            raise InputError(f"unknown pose source '{source}' (known: {', '.join(POSE_SOURCES)})")
        return self.root / POSE_SOURCES[source] / f"{seq}.txt"

    def velodyne_dir(self, seq: str) -> Path:
        return self.root / "velodyne" / seq

    def seqmap_path(self) -> Path | None:
        for candidate in (self.root / "seqmap.txt", self.root / "reference" / "seqmap.train.txt"):
            if candidate.is_file():
                return candidate
        return None

    def sequences(self) -> list[str]:
        """All sequences that have ground truth, sorted."""
        return sorted(p.stem for p in (self.root / "label_02").glob("*.txt"))

    def frame_counts(self) -> dict[str, int]:
        """Frames per sequence: from the seqmap if there is one, else from labels, detections and poses."""
        path = self.seqmap_path()
        if path is not None:
            return kitti.read_seqmap(path)
        return {seq: self.count_frames(seq) for seq in self.sequences()}

    def count_frames(self, seq: str) -> int:
        counts = [0]
        pose = self.root / "poses_orbslam3" / f"{seq}.txt"
        if pose.is_file():
            counts.append(sum(1 for line in read_text(pose).splitlines() if line.strip()))
        if self.label_path(seq).is_file():
            frames = kitti.read_tracking_file(self.label_path(seq), results=False).frame
            if len(frames):
                counts.append(int(frames.max()) + 1)
        return max(counts)

    def resolve_sequences(self, seqs: str | None) -> list[str]:
        """`--seqs 0000,0002` (or None for all) -> validated list."""
        available = self.sequences()
        if not seqs:
            if not available:
                raise InputError("no sequences found (label_02/*.txt is empty or missing)", str(self.root))
            return available
        wanted = [s.strip() for s in seqs.split(",") if s.strip()]
        if not wanted:
            raise InputError(f"--seqs {seqs!r} names no sequence (give e.g. --seqs 0000,0002, or leave it out for all)")
        missing = [s for s in wanted if s not in available]
        if missing:
            raise InputError(f"sequence(s) {', '.join(missing)} not found in {self.root / 'label_02'}")
        return wanted


def parse_categories(text: str) -> list[str]:
    cats = [c.strip() for c in text.split(",") if c.strip()]
    lookup = {c.lower(): c for c in CATEGORIES}
    out = []
    for c in cats:
        if c.lower() not in lookup:
            raise InputError(f"unknown category '{c}' (known: {', '.join(CATEGORIES)})")
        out.append(lookup[c.lower()])
    return out


@dataclass
class DetectionFrame:
    """One frame's detections of a data set, all categories in one table (categories in the order
    asked for, each in file order), boxes in the ego frame: the fields of a mot3d.detections message."""

    boxes: np.ndarray  # (N, 7) x y z l w h yaw
    scores: np.ndarray  # (N,)
    classes: list[str]
    alpha: np.ndarray  # (N,) observation angle, as in the file
    bbox2d: np.ndarray  # (N, 4) x1 y1 x2 y2 in pixels
    kitti_ry: np.ndarray | None = None  # (N,) KITTI heading, as in the file (boxes hold it wrapped, as a yaw)


def read_detection_frames(
    layout: KittiLayout, seq: str, detector: str, categories: list[str], n_frames: int
) -> list[DetectionFrame]:
    """DIR/detections/<detector>_<Category>/SSSS.txt of every category, split by frame. A missing
    file or a frame beyond `n_frames` is an InputError naming the file."""
    tables = []
    for category in categories:
        path = layout.detection_path(detector, category, seq)
        if not path.is_file():
            raise InputError(f"no detections for {category} (expected {path})", str(path))
        table = kitti.read_detections(path)
        beyond = np.flatnonzero(table.frame >= n_frames)
        if len(beyond):
            raise InputError(
                f"detection frame {int(table.frame[beyond[0]])} is beyond the sequence's {n_frames} frames",
                table.path,
                int(table.line[beyond[0]]),
            )
        tables.append(
            (
                category,
                table,
                kitti.kitti_to_ego_boxes(table.hwl, table.xyz, table.ry),
                kitti.frame_rows(table.frame, n_frames),
            )
        )
    frames = []
    for f in range(n_frames):
        rows = [(c, t, boxes, per_frame[f]) for c, t, boxes, per_frame in tables]
        frames.append(
            DetectionFrame(
                boxes=np.concatenate([boxes[i] for _, _, boxes, i in rows]),
                scores=np.concatenate([t.score[i] for _, t, _, i in rows]),
                classes=[c for c, _, _, i in rows for _ in range(len(i))],
                alpha=np.concatenate([t.alpha[i] for _, t, _, i in rows]),
                bbox2d=np.concatenate([t.bbox2d[i] for _, t, _, i in rows]),
                kitti_ry=np.concatenate([t.ry[i] for _, t, _, i in rows]),
            )
        )
    return frames


@dataclass
class EgoPoses:
    """A sequence's ego poses from the data set, in the boxes' frame."""

    matrices: np.ndarray  # (n_frames, 4, 4) world (= ego_0) <- ego_k
    body_from_ego: np.ndarray  # AB3DMOT's IMU frame <- ego, for the reference tracker's compensation
    ego_from_body: np.ndarray | None = None  # ... and its way back (not exactly the inverse)


def read_ego_poses(layout: KittiLayout, seq: str, source: str, n_frames: int) -> EgoPoses | None:
    """`source` "none" gives None; else DIR/poses_<source>/SSSS.txt (camera poses) as ego poses."""
    if source not in EGO_SOURCES:
        raise InputError(f"unknown ego source '{source}' (known: {', '.join(EGO_SOURCES)})")
    if source == "none":
        return None
    pose_path = layout.pose_path(source, seq)
    cam_poses = kitti.read_poses(pose_path)
    if len(cam_poses) < n_frames:
        raise InputError(f"{len(cam_poses)} poses for a sequence of {n_frames} frames", str(pose_path))
    calib = kitti.read_calib(layout.calib_path(seq))
    return EgoPoses(
        kitti.camera_poses_to_ego(cam_poses[:n_frames]),
        kitti.reference_body_from_ego(calib),
        kitti.reference_ego_from_body(calib),
    )
