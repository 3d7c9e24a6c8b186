"""Compare KITTI tracking result files exactly: text field by field, up to a consistent
renumbering of track ids."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path


def _rows(path) -> list[list[str]]:
    return [line.split() for line in Path(path).read_text().splitlines() if line.strip()]


def compare_results(ours_path, ref_path) -> dict:
    """Return counts: rows in each, rows matched, id-mapping conflicts, and the first of our rows
    without an identical reference row. A row matches a reference row whose fields other than the
    track id (field 2) are the same text (the same frame, type, boxes, angles and score as written)."""
    ours, ref = _rows(ours_path), _rows(ref_path)
    by_text = defaultdict(list)
    for j, fields in enumerate(ref):
        by_text[tuple(fields[:1] + fields[2:])].append(j)
    used = [False] * len(ref)
    mapping, reverse, conflicts, matched, unmatched = {}, {}, 0, 0, None
    for fields in ours:
        j = next((j for j in by_text.get(tuple(fields[:1] + fields[2:]), []) if not used[j]), None)
        if j is None:
            unmatched = unmatched or " ".join(fields)
            continue
        used[j] = True
        matched += 1
        a, b = fields[1], ref[j][1]
        if mapping.setdefault(a, b) != b or reverse.setdefault(b, a) != a:
            conflicts += 1
    return {
        "ours": len(ours),
        "reference": len(ref),
        "matched": matched,
        "id_conflicts": conflicts,
        "first_unmatched": unmatched,
    }
