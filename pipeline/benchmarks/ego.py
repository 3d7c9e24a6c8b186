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
    p.add_argument("--frames", type=int, default=400, help="frames of the default scene at 10 Hz (default: 400, the synth default)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    p.add_argument("--corridor-frames", type=int, default=60, help="frames of the degenerate corridor scene (default: 60; 0 skips it)")


def run(args) -> int:
    from pipeline.errors import InputError

    if args.frames < 2:
        raise InputError(f"--frames must be at least 2, got {args.frames}")
    print(f"mot3d bench ego: KISS-ICP ego-motion on the simulated 64-beam LiDAR, seed {args.seed}")
    run_default(args.frames, args.seed)
    if args.corridor_frames > 0:
        run_corridor(args.corridor_frames, args.seed)
    return 0


def run_default(frames: int, seed: int) -> None:
    from nodes.detector_replay.synth.scene import SCENES
    from pipeline.odometry_metrics import describe, trajectory_metrics

    result = odometry_run(SCENES["default"](), seed, frames)
    metrics = trajectory_metrics(result.estimated, result.truth)
    scan_points = statistics.median(result.scan_points)
    latency_ms = 1000.0 * statistics.median(result.latencies)
    print(f"default scene: {frames} frames, {metrics.path_length:.0f} m driven, median {scan_points:,.0f} points per scan")
    for line in describe(metrics, TARGET_DRIFT_PERCENT):
        print(f"  {line}")
    print(f"  ego_motion latency: median {latency_ms:.1f} ms per scan (target <= {TARGET_LATENCY_MS:.0f} ms), "
          f"{latency_ms / TARGET_LATENCY_MS:.2f} of the target")
    flagged = [i for i, r in enumerate(result.reliable) if not r]
    print(f"  poses marked unreliable: {len(flagged)} of {frames}" + (f" (frames {flagged[:10]}{' ...' if len(flagged) > 10 else ''})" if flagged else ""))


def run_corridor(frames: int, seed: int) -> None:
    import numpy as np

    from nodes.detector_replay.synth.scene import SCENES

    result = odometry_run(SCENES["corridor"](), seed, frames)
    flagged = [i for i, r in enumerate(result.reliable) if not r]
    end_error = float(np.linalg.norm(result.estimated[-1][:3, 3] - result.truth[-1][:3, 3]))
    first = f"first at frame {flagged[0]}" if flagged else "none"
    print(f"corridor scene (one wall, empty space): {frames} frames, poses marked unreliable: {len(flagged)} ({first}); "
          f"end-point error {end_error:.2f} m")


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
