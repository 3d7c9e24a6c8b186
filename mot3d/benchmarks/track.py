"""Tracking-loop speed per category on a KITTI-layout split, next to the original AB3DMOT."""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Frames/s of the original AB3DMOT tracking loop on the shared train split, measured on this
# kind of machine (../shared/docs/ab3dmot-reference.md), and its whole three-class run.
REFERENCE_FPS = {"Car": (132, 136), "Pedestrian": (550, 674), "Cyclist": (3658, 4411)}
REFERENCE_WHOLE_RUN_S = (54, 56)
DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "kitti"


def add_arguments(p) -> None:
    p.add_argument("--data", default=str(DEFAULT_DATA), help=f"KITTI-layout dataset (default: {DEFAULT_DATA})")
    p.add_argument("--detector", default="pointrcnn")
    p.add_argument("--seqs", default=None, help="comma-separated sequences (default: all)")
    p.add_argument("--mode", default="default", choices=["default", "reference"])
    p.add_argument("--ego", default="none", choices=["none", "orbslam3"])
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per category (default: 5)")
    p.add_argument(
        "--whole-runs", type=int, default=3, help="timed runs of the whole `mot3d track` process (default: 3)"
    )


def run(args) -> int:
    from nodes.tracker.offline import load_sequence, track_sequence
    from pipeline.formats.dataset import CATEGORIES, KittiLayout

    layout = KittiLayout(args.data)
    seqs = layout.resolve_sequences(args.seqs)
    counts = layout.frame_counts()
    print(
        f"mot3d bench track: {len(seqs)} sequences of {layout.root}, {args.mode} mode, ego {args.ego}, "
        f"median of {args.repeats} repeats (tracking loop only, no file I/O)"
    )
    print(f"{'category':<11} {'frames':>7} {'median s':>9} {'frames/s':>10} {'reference frames/s':>19} {'speed-up':>9}")
    for category in CATEGORIES:
        inputs = [
            load_sequence(layout, s, args.detector, [category], args.ego, counts.get(s) or layout.count_frames(s))
            for s in seqs
        ]
        track_sequence(inputs[0], [category], args.mode)  # warm-up (numba kernels, caches)
        times = [sum(track_sequence(inp, [category], args.mode)[1] for inp in inputs) for _ in range(args.repeats)]
        frames = sum(inp.n_frames for inp in inputs)
        median = statistics.median(times)
        lo, hi = REFERENCE_FPS[category]
        fps = frames / median
        print(
            f"{category:<11} {frames:>7} {median:>9.3f} {fps:>10,.0f} {f'{lo:,}-{hi:,}':>19} {fps / ((lo + hi) / 2):>8.1f}x"
        )

    walls = []
    with tempfile.TemporaryDirectory() as out:
        cmd = [
            sys.executable,
            "-m",
            "mot3d.cli",
            "track",
            "--data",
            str(layout.root),
            "--detector",
            args.detector,
            "--mode",
            args.mode,
            "--ego",
            args.ego,
            "--out",
            out,
        ] + (["--seqs", args.seqs] if args.seqs else [])
        for _ in range(args.whole_runs):
            start = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            walls.append(time.perf_counter() - start)
    median = statistics.median(walls)
    lo, hi = REFERENCE_WHOLE_RUN_S
    print(
        f"whole `mot3d track` process, 3 categories, incl. start-up, reading, writing: median {median:.2f} s wall "
        f"of {args.whole_runs} (original AB3DMOT: {lo}-{hi} s, {(lo + hi) / 2 / median:.0f}x)"
    )
    return 0
