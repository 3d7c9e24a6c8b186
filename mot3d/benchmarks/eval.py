"""Evaluation speed on the shared train split (3 classes, 3D IoU 0.25), next to the original script."""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

# The original AB3DMOT KITTI evaluation, 3D IoU 0.25, three classes, on the train split, measured
# on this kind of machine (../shared/docs/ab3dmot-reference.md): 120-124 s wall.
REFERENCE_WALL_S = (120, 124)
WALL_BUDGET_S = 2.4  # the target for the whole `mot3d eval` process
DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "kitti"
DEFAULT_RESULTS = DEFAULT_DATA / "reference" / "ab3dmot_ego_off" / "data_0"
PREFIX_FRAMES = 1000


def add_arguments(p) -> None:
    p.add_argument("--data", default=str(DEFAULT_DATA), help=f"KITTI-layout dataset (default: {DEFAULT_DATA})")
    p.add_argument("--results", default=str(DEFAULT_RESULTS), help=f"results folder (default: {DEFAULT_RESULTS})")
    p.add_argument(
        "--mode", default="reference", choices=["default", "reference"], help="evaluation mode (default: reference)"
    )
    p.add_argument("--repeats", type=int, default=5, help="timed in-process evaluations (default: 5)")
    p.add_argument(
        "--whole-runs", type=int, default=5, help="timed runs of the whole `mot3d eval` process (default: 5)"
    )


def run(args) -> int:
    from nodes.evaluator.config import EvalConfig
    from nodes.evaluator.offline import evaluate_kitti

    config = EvalConfig.from_mode(args.mode, "3d", 0.25)
    print(f"mot3d bench eval: {args.results} against {args.data}, 3 classes, 3D IoU 0.25, {args.mode} mode")
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        evaluate_kitti(args.data, args.results, config=config)
        times.append(time.perf_counter() - start)
    lo, hi = REFERENCE_WALL_S
    reference = (lo + hi) / 2
    median = statistics.median(times)
    print(
        f"in-process evaluate_kitti (read + evaluate): median {median:.3f} s of {args.repeats} "
        f"(min {min(times):.3f}, max {max(times):.3f})"
    )

    cmd = [
        sys.executable,
        "-m",
        "mot3d.cli",
        "eval",
        "--data",
        args.data,
        "--results",
        args.results,
        "--mode",
        args.mode,
    ]
    walls, cpus = [], []
    for _ in range(args.whole_runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    wall = statistics.median(walls)
    print(
        f"whole `mot3d eval` process (start-up, imports, reading, 3 classes, table): median {wall:.2f} s wall of "
        f"{args.whole_runs} (min {min(walls):.2f}, max {max(walls):.2f}), median {statistics.median(cpus):.2f} s CPU "
        f"(user + sys; less sensitive to other load on the machine); budget {WALL_BUDGET_S} s wall "
        f"{'met' if wall <= WALL_BUDGET_S else 'MISSED'}"
    )
    print(
        f"original script: {lo}-{hi} s -> {reference / wall:.0f}x faster (whole process), {reference / median:.0f}x (in-process)"
    )
    _bench_prefix(args, config)
    return 0


def _bench_prefix(args, config) -> None:
    """metrics() of a 1,000-frame prefix of one class, fed frame by frame, as the online node would."""
    from nodes.evaluator.engine import IncrementalEvaluator
    from nodes.evaluator.loading import load_ground_truth, load_results
    from nodes.evaluator.offline import evaluation_sequences
    from pipeline.formats.dataset import KittiLayout

    layout = KittiLayout(args.data)
    frames = []  # (seq, frame, gt, results) in stream order, longest sequences first
    for seq, n in sorted(evaluation_sequences(layout, None).items(), key=lambda kv: -kv[1]):
        gt, res = load_ground_truth(layout.label_path(seq), n), load_results(Path(args.results) / f"{seq}.txt", n)
        frames += [(seq, f, gt.select(gt.frame == f), res.select(res.frame == f)) for f in range(n)]
        if len(frames) >= PREFIX_FRAMES:
            break
    frames = frames[:PREFIX_FRAMES]
    cold, warm, adds = [], [], []
    for _ in range(args.repeats):
        ev = IncrementalEvaluator(config, ("car",))
        start = time.perf_counter()
        for item in frames[:-1]:
            ev.add_frame(*item)
        adds.append((time.perf_counter() - start) / (len(frames) - 1))
        start = time.perf_counter()
        ev.metrics()
        cold.append(time.perf_counter() - start)
        ev.add_frame(*frames[-1])
        start = time.perf_counter()
        ev.metrics()
        warm.append(time.perf_counter() - start)
    print(
        f"online: metrics() of a {len(frames)}-frame prefix, car: median {statistics.median(cold) * 1000:.0f} ms "
        f"on first query, {statistics.median(warm) * 1000:.0f} ms for the next query one frame later; "
        f"add_frame {statistics.median(adds) * 1000:.2f} ms per frame"
    )
