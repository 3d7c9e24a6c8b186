"""`mot3d track`: offline AB3DMOT tracking of a KITTI-layout dataset."""

from __future__ import annotations

import contextlib
import functools
import os
import time

WORKER_TIMEOUT_S = 600.0  # one sequence's load, tracking and formatting in a worker, at most


def _track_one(sequence: tuple[str, int], data: str, detector: str, categories: list[str], ego: str, mode: str):
    """Load, track and format one sequence (in a worker process: the workers import the tracker
    and read their sequences in parallel, so the parent never pays for either)."""
    import numpy as np

    from nodes.tracker.offline import load_sequence, results_text, track_sequence
    from pipeline.formats.dataset import KittiLayout

    seq, n_frames = sequence
    inp = load_sequence(KittiLayout(data), seq, detector, categories, ego, n_frames)
    outputs, seconds = track_sequence(inp, categories, mode)
    ids = np.concatenate([t.ids for t in outputs]) if outputs else np.zeros(0, np.int64)
    return seq, n_frames, results_text(outputs), len(ids), len(np.unique(ids)), seconds


def add_parser(sub) -> None:
    p = sub.add_parser(
        "track",
        help="track a KITTI-layout dataset offline (AB3DMOT)",
        description="Track every requested category of every sequence and write OUT/data_0/SSSS.txt "
        "(KITTI tracking result format, all categories in one file, ids unique per sequence).",
    )
    p.add_argument(
        "--data",
        required=True,
        help="dataset folder (label_02/, calib/, detections/<detector>_<Category>/, poses_orbslam3/)",
    )
    p.add_argument(
        "--detector",
        default="pointrcnn",
        help="detection set: reads detections/<detector>_<Category>/ (default: pointrcnn)",
    )
    p.add_argument(
        "--categories", default="Car,Pedestrian,Cyclist", help="comma-separated (default: Car,Pedestrian,Cyclist)"
    )
    p.add_argument("--seqs", default=None, help="comma-separated sequences (default: all in label_02/)")
    p.add_argument(
        "--ego", default="none", choices=["none", "orbslam3"], help="ego-motion compensation source (default: none)"
    )
    p.add_argument(
        "--mode",
        default="default",
        choices=["default", "reference"],
        help="default (fixed) or reference (AB3DMOT-exact)",
    )
    p.add_argument("--out", required=True, help="output folder; results go to OUT/data_0/")
    p.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="sequences tracked in parallel worker processes (default: min(2, cores))",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from pipeline.formats import kitti
    from pipeline.formats.dataset import KittiLayout, parse_categories
    from pipeline.formats.text import check_output_file, check_output_folder

    wall = time.perf_counter()
    console = Console(stderr=True)
    layout = KittiLayout(args.data)
    categories = parse_categories(args.categories)
    seqs = layout.resolve_sequences(args.seqs)
    out_dir = Path(args.out) / "data_0"
    check_output_folder(args.out, "--out")
    check_output_folder(out_dir, "--out")
    for seq in seqs:
        check_output_file(out_dir / f"{seq}.txt", "--out")
    counts = layout.frame_counts()
    frames_of = {s: counts.get(s) or layout.count_frames(s) for s in seqs}
    work = functools.partial(
        _track_one, data=args.data, detector=args.detector, categories=categories, ego=args.ego, mode=args.mode
    )
    texts, tracks, rows, loop_seconds = {}, 0, 0, 0.0
    columns = (TextColumn("tracking"), BarColumn(), MofNCompleteColumn(), TextColumn("frames"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress, _pool(args.jobs, len(seqs)) as pool:
        task = progress.add_task("track", total=sum(frames_of.values()))
        largest_first = sorted(frames_of.items(), key=lambda item: -item[1])
        results = _results(pool.imap_unordered(work, largest_first)) if pool else map(work, largest_first)
        for seq, n_frames, text, n_rows, n_tracks, seconds in results:
            texts[seq] = text
            rows, tracks, loop_seconds = rows + n_rows, tracks + n_tracks, loop_seconds + seconds
            progress.advance(task, n_frames)
    frames = sum(frames_of.values())

    for seq, text in sorted(texts.items()):
        kitti.write_text_atomic(out_dir / f"{seq}.txt", text)
    fps = frames / loop_seconds if loop_seconds > 0 else float("inf")
    print(
        f"tracked {len(seqs)} sequence(s), {frames} frames, {', '.join(categories)} ({args.mode} mode, ego {args.ego}): "
        f"{tracks} tracks, {rows} rows -> {out_dir}"
    )
    print(
        f"tracking loop: {loop_seconds:.3f} s, {fps:,.0f} frames/s (all categories per frame, summed over {args.jobs} "
        f"worker(s)); wall {time.perf_counter() - wall:.2f} s"
    )
    return 0


@contextlib.contextmanager
def _pool(jobs: int, n_tasks: int):
    """A process pool of fresh interpreters, or None for one job. Spawned, not forked: a fork of a
    process with other threads (a caller's zenoh session, rich's refresh) can inherit a lock one of
    them held, and the worker would wait on it for ever (seen: the three-host test's `mot3d track`)."""
    if jobs <= 1 or n_tasks <= 1:
        yield None
        return
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(min(jobs, n_tasks)) as pool:
        yield pool


def _results(iterator):
    """A pool's results, each within WORKER_TIMEOUT_S of the one before."""
    import multiprocessing

    while True:
        try:
            yield iterator.next(timeout=WORKER_TIMEOUT_S)
        except StopIteration:
            return
        except multiprocessing.TimeoutError:
            raise RuntimeError(f"mot3d track: no worker finished a sequence within {WORKER_TIMEOUT_S:.0f} s") from None
