"""KITTI-layout folders of renamed (and repeated) sequences: many concurrent streams from a few.

`renamed_dataset(src, out, {new: old})` lays out `out` as a KITTI tracking folder whose sequence
`new` is `src`'s sequence `old`: with `frames=None` every file is a symlink to the original (no
copy of the data), with `frames=K` the ground truth, detections and poses are cut to the first K
frames (written, since they are shortened). A `seqmap.txt` gives the frame counts. Used by the
sharding test (8 streams from the train sequences), `mot3d bench fleet` (N streams) and
`mot3d bench hosts`.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.formats import kitti
from pipeline.formats.dataset import POSE_SOURCES, KittiLayout


def stream_names(seqs: list[str], n: int, prefix: str = "s") -> dict[str, str]:
    """N stream names `<prefix>000`, ... each mapped to one of `seqs`, repeated in order."""
    return {f"{prefix}{i:03d}": seqs[i % len(seqs)] for i in range(n)}


def renamed_dataset(src: str | Path, out: str | Path, streams: dict[str, str], frames: int | None = None) -> Path:
    src_layout, out = KittiLayout(src), Path(out)
    counts = src_layout.frame_counts()
    lines = []
    for new, old in streams.items():
        n = counts.get(old) or src_layout.count_frames(old)
        n = n if frames is None else min(n, frames)
        files = [(src_layout.label_path(old), Path("label_02")), (src_layout.calib_path(old), Path("calib"))]
        for folder in sorted((src_layout.root / "detections").iterdir()):
            files.append((folder / f"{old}.txt", Path("detections") / folder.name))
        for folder in POSE_SOURCES.values():
            files.append((src_layout.root / folder / f"{old}.txt", Path(folder)))
        for source, folder in files:
            if not source.is_file():
                continue
            target = out / folder / f"{new}.txt"
            target.parent.mkdir(parents=True, exist_ok=True)
            if frames is None or folder.name == "calib":
                target.symlink_to(source.resolve())
            else:
                target.write_text(_first_frames(source, folder, n))
        lines.append(f"{new} empty 000000 {n:06d}")
    (out / "seqmap.txt").write_text("\n".join(lines) + "\n")
    return out


def _first_frames(path: Path, folder: Path, n: int) -> str:
    """The rows of frames < n of a labels (space-separated), detections (comma-separated) or
    poses (one line per frame) file."""
    rows = kitti.read_text(str(path)).splitlines()
    if folder.parts[0] in POSE_SOURCES.values():
        return "".join(line + "\n" for line in rows[:n])
    separator = "," if folder.parts[0] == "detections" else None
    kept = [line for line in rows if line.strip() and int(line.split(separator)[0]) < n]
    return "".join(line + "\n" for line in kept)
