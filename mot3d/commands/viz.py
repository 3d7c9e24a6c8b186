"""`mot3d viz`: bird's-eye-view pictures of a sequence's tracks with the evaluator's verdicts.

The sequence is evaluated as `mot3d eval --seqs SSSS` evaluates it (same loading, same engine,
same matching); `IncrementalEvaluator.verdicts` says, box by box, what the pass behind the
reported numbers decided, and mot3d/bev_figure.py draws it. The counts of what was drawn are
printed next to the evaluation's FP / FN / IDS / FRAG (over the whole sequence, they are equal).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser(
        "viz",
        help="bird's-eye view of tracks, ground truth and the evaluator's verdicts (GIF, MP4 or PNGs)",
        description="Draws, frame by frame from above, the ground truth, the tracks of RESULTS/SSSS.txt (coloured "
        "by id, with trails) and what the KITTI 3D MOT evaluation decided (false positives, missed objects, ID "
        "switches, fragmentations; the same matching as `mot3d eval`), over the LiDAR scan when "
        "DATA/velodyne/SSSS/ has it. --out FILE.gif (Pillow), FILE.mp4 (needs ffmpeg), FILE.png (one frame) or DIR/.",
    )
    p.add_argument(
        "--data", required=True, help="dataset folder (label_02/, calib/; velodyne/, poses_orbslam3/ if any)"
    )
    p.add_argument("--results", required=True, help="folder of SSSS.txt result files (KITTI tracking format)")
    p.add_argument("--seq", required=True, help="sequence, e.g. 0017")
    p.add_argument(
        "--frames", default=None, metavar="A:B", help="frames A to B-1 (either may be left out; default: all)"
    )
    p.add_argument(
        "--class", dest="category", default="car", help="evaluated class: car, pedestrian or cyclist (default: car)"
    )
    p.add_argument("--iou", default="3d", choices=["3d", "2d"], help="IoU of the evaluation (default: 3d)")
    p.add_argument("--threshold", type=float, default=None, help="minimum IoU of a match (default: 0.25 3D, 0.5 2D)")
    p.add_argument("--mode", default="default", choices=["default", "reference"], help="evaluation mode")
    p.add_argument("--out", required=True, help="FILE.gif, FILE.mp4, FILE.png (exactly one frame) or DIR/ (PNGs)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second of a GIF or MP4 (default: 10)")
    p.add_argument("--dpi", type=int, default=80, help="resolution (default: 80)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the verdicts drawn, frame by frame")
    p.set_defaults(func=run)


def parse_frames(text: str | None, n_frames: int) -> range:
    from pipeline.errors import InputError

    if not text:
        return range(n_frames)
    parts = text.split(":")
    try:
        if len(parts) == 1:
            start = int(parts[0])
            frames = range(start, start + 1)
        elif len(parts) == 2:
            frames = range(int(parts[0]) if parts[0] else 0, int(parts[1]) if parts[1] else n_frames)
        else:
            raise ValueError
    except ValueError:
        raise InputError(f"--frames must be A:B, A: , :B or A (frame numbers), not {text!r}") from None
    if frames.start < 0 or frames.stop > n_frames or len(frames) == 0:
        raise InputError(f"--frames {text}: the sequence has frames 0..{n_frames - 1}")
    return frames


def output_kind(out: str, frames: range) -> str:
    from pipeline.errors import InputError

    suffix = Path(out).suffix.lower()
    if out.endswith("/") or Path(out).is_dir() or not suffix:
        return "dir"
    if suffix == ".gif":
        return "gif"
    if suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise InputError("--out FILE.mp4 needs ffmpeg on the PATH (not found); use FILE.gif or DIR/ instead")
        return "mp4"
    if suffix == ".png":
        if len(frames) != 1:
            raise InputError(f"--out FILE.png draws one frame; --frames selects {len(frames)} (use DIR/ or .gif)")
        return "png"
    raise InputError(f"--out must end in .gif, .mp4, .png or / (a folder), not {out!r}")


def write_mp4(images, out: Path, fps: float) -> None:
    """H.264 through ffmpeg, fed raw RGB frames on its stdin (as matplotlib's FFMpegWriter does)."""
    import subprocess

    from pipeline.errors import InputError

    width, height = images[0].size
    command = ["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24"]
    command += ["-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"]
    command += ["-pix_fmt", "yuv420p", str(out)]
    done = subprocess.run(command, input=b"".join(image.tobytes() for image in images), capture_output=True)
    if done.returncode != 0:
        raise InputError(f"ffmpeg failed: {done.stderr.decode(errors='replace').strip()}", str(out))


def load_view(args):
    """The sequence evaluated as `mot3d eval` does, and what to draw for it."""
    import numpy as np

    from mot3d.bev_figure import MAX_POINTS, SequenceView, view_limits
    from nodes.evaluator.config import CLASS_SPECS, EvalConfig
    from nodes.evaluator.engine import IncrementalEvaluator
    from nodes.evaluator.offline import evaluation_sequences, load_sequence
    from pipeline.errors import InputError
    from pipeline.formats import kitti
    from pipeline.formats.dataset import KittiLayout, read_ego_poses
    from pipeline.formats.velodyne import read_scan

    category = args.category.lower()
    if category not in CLASS_SPECS:
        raise InputError(f"unknown class '{args.category}' (known: {', '.join(CLASS_SPECS)})")
    try:
        config = EvalConfig.from_mode(args.mode, args.iou, args.threshold)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    layout = KittiLayout(args.data)
    n_frames = evaluation_sequences(layout, [args.seq])[args.seq]
    gt, results = load_sequence(layout, Path(args.results), args.seq, n_frames, config)
    evaluator = IncrementalEvaluator(config, [category])
    evaluator.add_sequence(args.seq, n_frames, gt, results)
    metrics = evaluator.metrics().metrics[category]
    verdicts = evaluator.verdicts(category)
    types = list(CLASS_SPECS[category].types)
    gt_class = gt.select(np.isin(gt.obj_type.astype(str), types) & (gt.track_id != -1))
    res_class = results.select(np.isin(results.obj_type.astype(str), types) & (results.track_id != -1))
    frames = parse_frames(args.frames, n_frames)

    def shown(objs):
        return objs.boxes[(objs.frame >= frames.start) & (objs.frame < frames.stop)]

    poses_file = layout.root / "poses_orbslam3" / f"{args.seq}.txt"
    poses = read_ego_poses(layout, args.seq, "orbslam3", n_frames).matrices if poses_file.is_file() else None
    scans = None
    if layout.velodyne_dir(args.seq).is_dir():
        ego_from_velo = kitti.ego_from_velo(kitti.read_calib(layout.calib_path(args.seq)))
        rng = np.random.default_rng(0)

        def scans(frame: int):
            path = layout.velodyne_dir(args.seq) / f"{frame:06d}.bin"
            if not path.is_file():
                return None
            points = read_scan(path)[0][:, :3].astype(float)
            if len(points) > MAX_POINTS:
                points = points[rng.choice(len(points), MAX_POINTS, replace=False)]
            return points @ ego_from_velo[:3, :3].T + ego_from_velo[:3, 3]

    view = SequenceView(
        seq=args.seq,
        category=category,
        threshold=verdicts.threshold,
        verdicts=verdicts,
        gt_boxes={(int(f), int(i)): b for f, i, b in zip(gt_class.frame, gt_class.track_id, gt_class.boxes)},
        res_boxes={(int(f), int(i)): b for f, i, b in zip(res_class.frame, res_class.track_id, res_class.boxes)},
        poses=poses,
        scans=scans,
        limits=view_limits([shown(gt_class), shown(res_class)]),
    )
    return view, frames, metrics, n_frames


def run(args) -> int:
    from mot3d.bev_figure import VERDICT_KEYS, FrameRenderer

    view, frames, metrics, n_frames = load_view(args)
    kind = output_kind(args.out, frames)
    out = Path(args.out)
    (out if kind == "dir" else out.parent).mkdir(parents=True, exist_ok=True)
    renderer = FrameRenderer(view, args.dpi)
    per_frame, images = [], []
    try:
        for frame in frames:
            image, drawn = renderer.render(frame)
            per_frame.append({"frame": frame, **drawn})
            if kind == "dir":
                image.save(out / f"{args.seq}_{frame:06d}.png")
            elif kind == "png":
                image.save(out)
            else:
                images.append(image)
    finally:
        renderer.close()
    if kind == "gif":  # as matplotlib's PillowWriter writes it
        images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / args.fps), loop=0)
    elif kind == "mp4":
        write_mp4(images, out, args.fps)

    totals = {k: sum(f[k] for f in per_frame) for k in VERDICT_KEYS}
    evaluated = {"false_positives": "FP", "missed": "FN", "id_switches": "IDS", "fragmentations": "FRAG"}
    whole = len(frames) == n_frames
    print(
        f"mot3d viz: {len(frames)} frame(s) of {args.seq} ({view.category}) -> {out}; drawn: "
        + ", ".join(f"{k.replace('_', ' ')} {totals[k]}" for k in VERDICT_KEYS)
    )
    print(
        f"mot3d eval of {args.seq} ({view.category}, {'all tracks' if view.threshold is None else f'best threshold {view.threshold:.4f}'}): "
        + ", ".join(f"{evaluated[k]} {metrics[evaluated[k]]}" for k in VERDICT_KEYS)
        + ("" if whole else " (over the whole sequence)")
    )
    if args.json:
        record = {
            "seq": args.seq,
            "class": view.category,
            "threshold": view.threshold,
            "drawn": totals,
            "evaluation": {v: metrics[v] for v in evaluated.values()},
            "frames": per_frame,
        }
        Path(args.json).write_text(json.dumps(record, indent=1) + "\n")
    sys.stdout.flush()
    return 0
