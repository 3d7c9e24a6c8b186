"""Reading and checking ground truth and tracker results for the evaluation (errors name file and line)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nodes.evaluator.config import CLASS_SPECS, DONTCARE, KITTI_TYPES
from nodes.evaluator.objects import Objects, lower_case
from pipeline.errors import InputError
from pipeline.formats.kitti import (
    KITTI_IMAGE_SIZE,
    TrackingTable,
    image_from_ego,
    missing_bbox2d,
    read_calib,
    read_tracking_file,
)


def load_ground_truth(path: Path, n_frames: int) -> Objects:
    table = read_tracking_file(path, results=False)
    _check_frames(table, n_frames)
    return Objects.from_table(table)


def load_results(path: Path, n_frames: int, iou: str = "3d", calib_path: Path | None = None) -> Objects:
    """A KITTI tracking result file (18 fields). Rejects unknown or DontCare types, negative ids other
    than -1 (rows with id -1 are skipped, as KITTI does), frames outside the sequence, a (frame, id)
    pair that occurs twice within one evaluated class, and box sizes that are not positive where the
    evaluation uses the 3D box (3D IoU, or a row without a 2D box). A row whose 2D box is missing
    (`kitti.missing_bbox2d`: all four -1 or all four 0) gets the image box of its 3D box, projected
    with the calibration `calib_path` and clipped to KITTI's 1242 x 375 image."""
    if path.is_dir():
        raise InputError("results file for this sequence is a folder, not a file", str(path))
    if not path.is_file():
        raise InputError("results file for this sequence is missing", str(path))
    table = read_tracking_file(path, results=True)
    types = lower_case(table.obj_type)
    unknown = ~np.isin(types.astype(str), [t for t in KITTI_TYPES if t != DONTCARE])
    if np.any(unknown):
        i = int(np.flatnonzero(unknown)[0])
        known = ", ".join(k for k in KITTI_TYPES if k != DONTCARE)
        raise InputError(
            f"unknown object type '{table.obj_type[i]}' in a result row (known: {known}; case-insensitive)",
            table.path,
            int(table.line[i]),
        )
    bad = np.flatnonzero(table.track_id < -1)
    if len(bad):
        raise InputError(f"negative track id {int(table.track_id[bad[0]])}", table.path, int(table.line[bad[0]]))
    _check_frames(table, n_frames)
    for spec in CLASS_SPECS.values():
        _check_unique_ids(table, np.isin(types, spec.types) & (table.track_id != -1))
    without_2d = missing_bbox2d(table.bbox2d) & (table.track_id != -1)
    _check_sizes(table, (table.track_id != -1) if iou == "3d" else without_2d)
    objects = Objects.from_table(table)
    if not without_2d.any():
        return objects
    if calib_path is None or not Path(calib_path).is_file():
        first = int(table.line[np.flatnonzero(without_2d)[0]])
        raise InputError(
            f"{int(without_2d.sum())} result row(s) without a 2D box (all four bbox values -1 or 0); projecting their "
            f"3D boxes needs the sequence's calibration {calib_path or '(none given)'}, which is missing",
            table.path,
            first,
        )
    return objects.with_projected_bbox2d(image_from_ego(read_calib(calib_path)), KITTI_IMAGE_SIZE)


def _check_sizes(table: TrackingTable, rows: np.ndarray) -> None:
    bad = np.flatnonzero(rows & ~np.all(table.hwl > 0, axis=1))
    if len(bad):
        h, w, length = table.hwl[bad[0]].tolist()
        raise InputError(
            f"box size (h w l) must be positive, found {h:g} {w:g} {length:g}", table.path, int(table.line[bad[0]])
        )


def _check_frames(table: TrackingTable, n_frames: int) -> None:
    bad = np.flatnonzero(table.frame >= n_frames)
    if len(bad):
        raise InputError(
            f"frame {int(table.frame[bad[0]])} is beyond the sequence's {n_frames} frames (seqmap)",
            table.path,
            int(table.line[bad[0]]),
        )


def _check_unique_ids(table: TrackingTable, rows: np.ndarray) -> None:
    idx = np.flatnonzero(rows)
    order = idx[np.lexsort((table.line[idx], table.track_id[idx], table.frame[idx]))]
    f, t = table.frame[order], table.track_id[order]
    dup = np.flatnonzero((f[1:] == f[:-1]) & (t[1:] == t[:-1]))
    if len(dup):
        first, second = order[dup[0]], order[dup[0] + 1]
        raise InputError(
            f"track id {int(t[dup[0]])} occurs twice in frame {int(f[dup[0]])} (also on line {int(table.line[first])})",
            table.path,
            int(table.line[second]),
        )
