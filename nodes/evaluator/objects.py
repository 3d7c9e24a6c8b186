"""Rows of ground truth or tracker output, and the per-frame overlaps the evaluation needs.

Every overlap is computed once, those of all the frames of a batch in one compiled call of the
shared geometry (pipeline.geometry.blockwise_overlaps), and flattened into (row, column, value)
pair arrays.

Results without a 2D box (a LiDAR-only tracker; `kitti.missing_bbox2d`: all four -1 or all four
0) get the image box of their 3D box (`with_projected_bbox2d`), so the rules that look at the
image — the 25 px minimum height of an unmatched result, DontCare regions, 2D IoU — treat them
like any other tracker's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.formats.kitti import TrackingTable, kitti_to_ego_boxes, missing_bbox2d
from pipeline.geometry import blockwise_overlaps, project_boxes_to_image


@dataclass
class Objects:
    """Object rows (KITTI tracking semantics), sorted by frame.

    `boxes` are ego-frame boxes `x y z l w h yaw` (pipeline.geometry); `bbox2d` the 2D image box
    `x1 y1 x2 y2` in pixels; `obj_type` lower-case KITTI type names ("car", "van", "dontcare", ...).
    Ground truth carries `truncated` / `occluded` levels; tracker output carries `score`."""

    frame: np.ndarray  # (n,) int
    track_id: np.ndarray  # (n,) int
    obj_type: np.ndarray  # (n,) str
    bbox2d: np.ndarray  # (n, 4)
    boxes: np.ndarray  # (n, 7)
    truncated: np.ndarray  # (n,) int
    occluded: np.ndarray  # (n,) int
    score: np.ndarray  # (n,) float

    def __len__(self) -> int:
        return len(self.frame)

    def select(self, mask) -> Objects:
        return Objects(*(getattr(self, name)[mask] for name in _FIELDS))

    @staticmethod
    def from_table(table: TrackingTable) -> Objects:
        """A KITTI tracking label / result table -> Objects (stable-sorted by frame)."""
        t = (
            table
            if np.all(table.frame[1:] >= table.frame[:-1])
            else table.select(np.argsort(table.frame, kind="stable"))
        )
        return Objects(
            frame=t.frame.astype(np.int64),
            track_id=t.track_id.astype(np.int64),
            obj_type=lower_case(t.obj_type),
            bbox2d=np.asarray(t.bbox2d, dtype=float).reshape(-1, 4),
            boxes=kitti_to_ego_boxes(t.hwl, t.xyz, t.ry),
            truncated=np.trunc(t.truncated).astype(np.int64),  # the script reads levels with int(float(.))
            occluded=np.trunc(t.occluded).astype(np.int64),
            score=np.asarray(t.score, dtype=float),
        )

    @staticmethod
    def of_frame(frame: int, track_id, obj_type, bbox2d, boxes, score=None, truncated=None, occluded=None) -> Objects:
        """The objects of one frame (e.g. decoded from a message). Missing levels are 0, missing scores nan."""
        track_id = np.asarray(track_id, dtype=np.int64).reshape(-1)
        n = len(track_id)

        def column(values, fill, dtype):
            return np.full(n, fill, dtype=dtype) if values is None else np.asarray(values, dtype=dtype).reshape(-1)

        return Objects(
            frame=np.full(n, int(frame), dtype=np.int64),
            track_id=track_id,
            obj_type=np.array([str(s).lower() for s in obj_type], dtype=object).reshape(-1),
            bbox2d=np.asarray(bbox2d, dtype=float).reshape(n, 4),
            boxes=np.asarray(boxes, dtype=float).reshape(n, 7),
            truncated=column(truncated, 0, np.int64),
            occluded=column(occluded, 0, np.int64),
            score=column(score, np.nan, float),
        )

    def with_projected_bbox2d(self, image_from_ego: np.ndarray, image_size) -> Objects:
        """These objects with each missing 2D box (`kitti.missing_bbox2d`) replaced by the image
        box of the 3D box (`pipeline.geometry.project_boxes_to_image`, clipped to `image_size`)."""
        missing = missing_bbox2d(self.bbox2d)
        if not missing.any():
            return self
        bbox2d = self.bbox2d.copy()
        bbox2d[missing] = project_boxes_to_image(self.boxes[missing], image_from_ego, image_size)
        return replace(self, bbox2d=bbox2d)

    @staticmethod
    def empty() -> Objects:
        return Objects.of_frame(0, [], [], np.zeros((0, 4)), np.zeros((0, 7)))


def lower_case(names: np.ndarray) -> np.ndarray:
    """Lower-cased copy of an array of strings (one .lower() per distinct name)."""
    if len(names) == 0:
        return np.zeros(0, dtype=object)
    unique, inverse = np.unique(np.asarray(names, dtype=str), return_inverse=True)
    return np.array([u.lower() for u in unique.tolist()], dtype=object)[inverse.reshape(-1)]


_FIELDS = ("frame", "track_id", "obj_type", "bbox2d", "boxes", "truncated", "occluded", "score")


def same_frame_pairs(frame_a: np.ndarray, values_a: np.ndarray, frame_b: np.ndarray, values_b: np.ndarray, kind: str):
    """All (i, j) with frame_a[i] == frame_b[j] and their `kind` overlap (one of
    pipeline.geometry.OVERLAP_KINDS) of values_a[i] and values_b[j].

    Both inputs sorted by frame; the overlaps of every frame with rows on both sides come from one
    compiled call (geometry.blockwise_overlaps). Returns (i, j, value) arrays in frame order,
    row-major within a frame."""
    frames = np.intersect1d(frame_a, frame_b)
    if len(frames) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    a0, a1 = np.searchsorted(frame_a, frames, "left"), np.searchsorted(frame_a, frames, "right")
    b0, b1 = np.searchsorted(frame_b, frames, "left"), np.searchsorted(frame_b, frames, "right")
    values = blockwise_overlaps(values_a, values_b, a0, a1, b0, b1, kind)
    na, nb = a1 - a0, b1 - b0
    sizes = na * nb
    start = np.repeat(np.cumsum(sizes) - sizes, sizes)
    k = np.arange(int(sizes.sum())) - start
    width = np.repeat(nb, sizes)
    i = np.repeat(a0, sizes) + k // width
    j = np.repeat(b0, sizes) + k % width
    return i, j, values


def iou_pairs(gt: Objects, results: Objects, kind: str):
    """Same-frame (gt row, result row, IoU) triples: 3D IoU of the boxes or IoU of the 2D boxes."""
    if kind == "3d":
        return same_frame_pairs(gt.frame, gt.boxes, results.frame, results.boxes, "iou_3d")
    return same_frame_pairs(gt.frame, gt.bbox2d, results.frame, results.bbox2d, "image_iou")


def dontcare_covered(results: Objects, dontcare: Objects, min_fraction: float) -> np.ndarray:
    """Per result row: does a DontCare region of its frame cover more than `min_fraction` of its 2D box?"""
    covered = np.zeros(len(results), dtype=bool)
    i, _, fraction = same_frame_pairs(
        results.frame, results.bbox2d, dontcare.frame, dontcare.bbox2d, "image_overlap_of_first"
    )
    covered[i[fraction > min_fraction]] = True
    return covered
