"""`mot3d track`: offline AB3DMOT tracking of a KITTI-layout dataset."""
from __future__ import annotations

import time


def add_parser(sub) -> None:
    p = sub.add_parser("track", help="track a KITTI-layout dataset offline (AB3DMOT)",
                       description="Track every requested category of every sequence and write OUT/data_0/SSSS.txt "
                                   "(KITTI tracking result format, all categories in one file, ids unique per sequence).")
    p.add_argument("--data", required=True, help="dataset folder (label_02/, calib/, detections/<detector>_<Category>/, poses_orbslam3/)")
    p.add_argument("--detector", default="pointrcnn", help="detection set: reads detections/<detector>_<Category>/ (default: pointrcnn)")
    p.add_argument("--categories", default="Car,Pedestrian,Cyclist", help="comma-separated (default: Car,Pedestrian,Cyclist)")
    p.add_argument("--seqs", default=None, help="comma-separated sequences (default: all in label_02/)")
    p.add_argument("--ego", default="none", choices=["none", "orbslam3"], help="ego-motion compensation source (default: none)")
    p.add_argument("--mode", default="default", choices=["default", "reference"], help="default (fixed) or reference (AB3DMOT-exact)")
    p.add_argument("--out", required=True, help="output folder; results go to OUT/data_0/")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from pipeline.formats import kitti
    from pipeline.formats.dataset import KittiLayout, parse_categories
    from pipeline.kitti_tracking import format_results, load_sequence, track_sequence

    wall = time.perf_counter()
    console = Console(stderr=True)
    layout = KittiLayout(args.data)
    categories = parse_categories(args.categories)
    seqs = layout.resolve_sequences(args.seqs)
    counts = layout.frame_counts()
    inputs = [load_sequence(layout, s, args.detector, categories, args.ego, counts.get(s) or layout.count_frames(s)) for s in seqs]

    texts, frames, tracks, rows, loop_seconds = {}, 0, 0, 0, 0.0
    columns = (TextColumn("tracking {task.fields[seq]}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        task = progress.add_task("track", total=sum(i.n_frames for i in inputs), seq="")
        for inp in inputs:
            progress.update(task, seq=inp.seq)
            outputs, seconds = track_sequence(inp, categories, args.mode)
            texts[inp.seq], n_rows, n_tracks = format_results(outputs, categories)
            frames, rows, tracks, loop_seconds = frames + inp.n_frames, rows + n_rows, tracks + n_tracks, loop_seconds + seconds
            progress.advance(task, inp.n_frames)

    out_dir = Path(args.out) / "data_0"
    for seq, text in texts.items():
        kitti.write_text_atomic(out_dir / f"{seq}.txt", text)
    fps = frames / loop_seconds if loop_seconds > 0 else float("inf")
    print(f"tracked {len(seqs)} sequence(s), {frames} frames, {', '.join(categories)} ({args.mode} mode, ego {args.ego}): "
          f"{tracks} tracks, {rows} rows -> {out_dir}")
    print(f"tracking loop: {loop_seconds:.3f} s, {fps:,.0f} frames/s (all categories per frame); wall {time.perf_counter() - wall:.2f} s")
    return 0
