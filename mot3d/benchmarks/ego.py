"""LiDAR ego-motion accuracy and latency on the synthetic scenario, against its ground truth.

Simulates the 64-beam LiDAR along the default scene (and the degenerate corridor scene), runs
the ego_motion core (KISS-ICP with deskewing and the reliability checks) frame by frame, and
prints: the absolute trajectory error (RMSE after a rigid alignment), drift as the KITTI
odometry metric (translation %, rotation deg/100 m, averaged over sub-trajectories of 100, 200,
... m), the end-point drift, the median latency per scan (only the ego_motion update is timed;
scans are cast beforehand, in batches), and which poses the core marked unreliable.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

TARGET_DRIFT_PERCENT = 0.5
TARGET_LATENCY_MS = 70.0
SCAN_BATCH = 40  # scans simulated ahead of their (timed) ego-motion updates


def add_arguments(p) -> None:
    p.add_argument(
        "--frames", type=int, default=400, help="frames of the default scene at 10 Hz (default: 400, the synth default)"
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    p.add_argument(
        "--corridor-frames",
        type=int,
        default=60,
        help="frames of the degenerate corridor scene (default: 60; 0 skips it)",
    )
    p.add_argument(
        "--tracking",
        action="store_true",
        help="instead: tracking sAMOTA per class through the streaming pipeline with KISS-ICP poses, with the true "
        "poses (the synth's exact --ego orbslam3) and without ego compensation",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=10.0,
        help="with --tracking: replay frames/s (default: 10, the LiDAR's rate; 0 = as fast as ego_motion takes the scans)",
    )
    p.add_argument(
        "--out",
        default="out/bench-ego",
        help="with --tracking: folder for the scenario (cached) and the runs (default: out/bench-ego)",
    )


def run(args) -> int:
    from pipeline.errors import InputError

    if args.frames < 2:
        raise InputError(f"--frames must be at least 2, got {args.frames}")
    if args.tracking:
        return run_tracking(args.frames, args.seed, args.out, args.rate)
    print(f"mot3d bench ego: KISS-ICP ego-motion on the simulated 64-beam LiDAR, seed {args.seed}")
    run_default(args.frames, args.seed)
    if args.corridor_frames > 0:
        run_corridor(args.corridor_frames, args.seed)
    return 0


def run_default(frames: int, seed: int) -> None:
    from nodes.detector_replay.synth.scene import SCENES
    from nodes.ego_motion.odometry_metrics import describe, trajectory_metrics

    result = odometry_run(SCENES["default"](), seed, frames)
    metrics = trajectory_metrics(result.estimated, result.truth)
    scan_points = statistics.median(result.scan_points)
    latency_ms = 1000.0 * statistics.median(result.latencies)
    print(
        f"default scene: {frames} frames, {metrics.path_length:.0f} m driven, median {scan_points:,.0f} points per scan"
    )
    for line in describe(metrics, TARGET_DRIFT_PERCENT):
        print(f"  {line}")
    print(
        f"  ego_motion latency: median {latency_ms:.1f} ms per scan (target <= {TARGET_LATENCY_MS:.0f} ms), "
        f"{latency_ms / TARGET_LATENCY_MS:.2f} of the target"
    )
    flagged = [i for i, r in enumerate(result.reliable) if not r]
    print(
        f"  poses marked unreliable: {len(flagged)} of {frames}"
        + (f" (frames {flagged[:10]}{' ...' if len(flagged) > 10 else ''})" if flagged else "")
    )


def run_corridor(frames: int, seed: int) -> None:
    import numpy as np

    from nodes.detector_replay.synth.scene import SCENES

    result = odometry_run(SCENES["corridor"](), seed, frames)
    flagged = [i for i, r in enumerate(result.reliable) if not r]
    end_error = float(np.linalg.norm(result.estimated[-1][:3, 3] - result.truth[-1][:3, 3]))
    first = f"first at frame {flagged[0]}" if flagged else "none"
    print(
        f"corridor scene (one wall, empty space): {frames} frames, poses marked unreliable: {len(flagged)} ({first}); "
        f"end-point error {end_error:.2f} m"
    )


TRACKING_EGO = (("kiss-icp", "KISS-ICP poses"), ("orbslam3", "true poses"), ("none", "no compensation"))
TARGET_SAMOTA_GAP = 0.01  # KISS-ICP within 1.0 sAMOTA (points of %) of the true poses


def run_tracking(frames: int, seed: int, out: str, rate: float) -> int:
    """The default scenario tracked through `mot3d run` with each pose source; sAMOTA per class."""
    import json
    from pathlib import Path

    from mot3d.commands.demo import synthesise_if_needed
    from mot3d.commands.run import run_and_write
    from mot3d.dataset_run import RunOptions
    from pipeline.formats.dataset import CATEGORIES

    root = Path(out)
    data = root / "data"
    synthesise_if_needed(data, seed, frames, "default")
    print(
        f"mot3d bench ego --tracking: the default scenario ({frames} frames, seed {seed}) through detector_replay -> "
        f"[ego_motion ->] tracker -> evaluator, default mode, replay at {rate:g} frames/s"
    )
    scores, problems = {}, []
    for ego, label in TRACKING_EGO:
        start = time.perf_counter()
        options = RunOptions.for_dataset(
            data=str(data), seqs=["0000"], ego=ego, rate=rate, log_dir=str(root / ego / "logs")
        )
        result, summary = run_and_write(options, root / ego, echo=False)
        if (
            result.exit_code != 0
            or not summary.final_metrics
            or summary.gaps
            or any(summary.frames_without_tracks.values())
        ):
            problems.append(
                f"{label}: exit code {result.exit_code}, gaps {summary.gaps}, "
                f"frames without tracks {summary.frames_without_tracks}"
            )
        scores[ego] = {
            c: v["sAMOTA"] for c, v in json.loads((root / ego / "metrics.json").read_text()).items() if c != "verdict"
        }
        print(f"  {label:16s} ({ego}): {time.perf_counter() - start:.1f} s")
    print(
        f"  {'class':12s} {'KISS-ICP':>9s} {'true':>9s} {'none':>9s}   KISS-ICP - true (target > -{100 * TARGET_SAMOTA_GAP:.1f})   KISS-ICP - none (target > 0)"
    )
    met = True
    for c in (c.lower() for c in CATEGORIES):
        kiss, truth, none = (scores[e].get(c) for e, _ in TRACKING_EGO)
        gap_ok, none_ok = kiss >= truth - TARGET_SAMOTA_GAP, kiss > none
        met &= gap_ok and none_ok
        print(
            f"  {c:12s} {100 * kiss:9.2f} {100 * truth:9.2f} {100 * none:9.2f}   {100 * (kiss - truth):+8.2f} {'ok' if gap_ok else 'MISSED':6s}"
            f"                          {100 * (kiss - none):+8.2f} {'ok' if none_ok else 'MISSED'}"
        )
    for problem in problems:
        print(f"  problem: {problem}")
    print(f"  targets: {'met' if met else 'NOT met'} (sAMOTA in %; outputs in {root})")
    return 0


@dataclass
class OdometryRun:
    estimated: list = field(default_factory=list)  # 4x4 poses world <- ego from the ego_motion core
    truth: list = field(default_factory=list)  # the simulated ones, first frame = identity
    reliable: list = field(default_factory=list)
    latencies: list = field(default_factory=list)  # s per ego_motion update
    scan_points: list = field(default_factory=list)


def odometry_run(scene_config, seed: int, frames: int) -> OdometryRun:
    """Simulate `frames` scans of the scene and estimate the ego motion from them."""
    from dataclasses import replace

    import numpy as np

    from nodes.detector_replay.synth.lidar import LidarSimulator
    from nodes.detector_replay.synth.scene import build_scene
    from nodes.ego_motion.core import EgoMotionEstimator

    scene = build_scene(replace(scene_config, duration=(frames - 1) / 10.0), seed)
    simulator = LidarSimulator(scene, seed=seed)
    estimator = EgoMotionEstimator()
    first = np.linalg.inv(scene.ego_pose(0.0))
    out = OdometryRun()
    # scans are cast in batches, so the ray caster's worker threads are idle while updates are timed
    for batch in range(0, frames, SCAN_BATCH):
        times = [frame / 10.0 for frame in range(batch, min(frames, batch + SCAN_BATCH))]
        scans = [simulator.scan(t) for t in times]
        for t, scan in zip(times, scans):
            start = time.perf_counter()
            estimate = estimator.update(scan.points, scan.times)
            out.latencies.append(time.perf_counter() - start)
            out.estimated.append(estimate.pose)
            out.truth.append(first @ scene.ego_pose(t))
            out.reliable.append(estimate.reliable)
            out.scan_points.append(len(scan.points))
    return out
