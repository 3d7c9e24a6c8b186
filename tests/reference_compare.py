"""Compare KITTI tracking result files row for row, up to a consistent renumbering of ids."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from pipeline.formats.kitti import TrackingTable, read_tracking_file


def _rows(table: TrackingTable) -> np.ndarray:
    return np.concatenate([table.hwl, table.xyz, table.ry[:, None]], axis=1)


def compare_results(ours_path, ref_path, tol: float = 1e-3) -> dict:
    """Return counts: rows in each, rows matched, id-mapping conflicts. A row matches a reference
    row of the same frame and type whose box (h w l x y z, ry mod 2 pi) is within `tol`."""
    ours, ref = read_tracking_file(ours_path, results=True), read_tracking_file(ref_path, results=True)
    by_key = defaultdict(list)
    for i in range(len(ref)):
        by_key[(int(ref.frame[i]), ref.obj_type[i])].append(i)
    ob, rb = _rows(ours), _rows(ref)
    used = np.zeros(len(ref), bool)
    mapping, reverse, conflicts, matched = {}, {}, 0, 0
    for i in range(len(ours)):
        for j in by_key.get((int(ours.frame[i]), ours.obj_type[i]), []):
            if used[j]:
                continue
            d = np.abs(ob[i] - rb[j])
            d[6] = abs((ob[i, 6] - rb[j, 6] + np.pi) % (2 * np.pi) - np.pi)
            if d.max() <= tol:
                used[j] = True
                matched += 1
                a, b = int(ours.track_id[i]), int(ref.track_id[j])
                if mapping.setdefault(a, b) != b or reverse.setdefault(b, a) != a:
                    conflicts += 1
                break
    return {"ours": len(ours), "reference": len(ref), "matched": matched, "id_conflicts": conflicts}
