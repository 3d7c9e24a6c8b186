"""`mot3d synth`: write the synthetic driving scenario as a KITTI-layout data set."""

from __future__ import annotations

import time

from pipeline.errors import InputError


def add_parser(sub) -> None:
    p = sub.add_parser(
        "synth",
        help="write a deterministic synthetic scenario in the KITTI tracking layout",
        description="Simulate an ego car on a curved road (a 90-degree turn, a crossing, a roundabout-like "
        "bend) among cars, vans, pedestrians and cyclists, and write ground truth, calibration, "
        "PointRCNN-like detections, camera poses and seqmap.txt under OUT.",
    )
    p.add_argument(
        "--out", required=True, help="output folder (label_02/, calib/, detections/, poses_orbslam3/, seqmap.txt)"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="random seed of sequence 0000; sequence i uses seed + i (default: 0)"
    )
    p.add_argument("--frames", type=int, default=None, help="frames per sequence at 10 Hz (default: 400)")
    p.add_argument("--sequences", type=int, default=1, help="number of sequences 0000, 0001, ... (default: 1)")
    p.add_argument(
        "--scene",
        default="default",
        choices=["default", "corridor"],
        help="default: the town drive; corridor: a straight road between one long wall and empty space, "
        "scripted road users only (a degenerate case for LiDAR odometry)",
    )
    p.add_argument(
        "--lidar",
        action="store_true",
        help="also simulate the 64-beam LiDAR: velodyne/SSSS/NNNNNN.bin (+ .time.npy per-point times), ~2 MB per frame",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from dataclasses import replace

    from nodes.detector_replay.synth.scene import SCENES
    from nodes.detector_replay.synth.writer import SynthConfig, write_dataset

    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.sequences < 1:
        raise InputError(f"--sequences must be at least 1, got {args.sequences}")
    config = SynthConfig(scene=SCENES[args.scene]())
    if args.frames is not None:
        config = replace(config, frames=args.frames)
    start = time.perf_counter()
    summaries = write_dataset(args.out, config, seed=args.seed, sequences=args.sequences)
    for s in summaries:
        labelled = ", ".join(f"{t} {s.labels[t]} ({s.tracks[t]} tracks)" for t in sorted(s.tracks))
        found = ", ".join(f"{c} {n}" for c, n in s.detections.items())
        print(f"sequence {s.name} (seed {s.seed}): {s.frames} frames, {s.seconds:.2f} s")
        print(f"  labels: {labelled}, DontCare {s.labels['DontCare']}")
        print(f"  detections: {found}")
    if args.lidar:
        from nodes.detector_replay.synth.lidar import write_sequence_scans

        for s in summaries:
            lidar_start = time.perf_counter()
            points = write_sequence_scans(args.out, config, s.seed, s.name)
            print(
                f"  lidar: {s.frames} scans, {points / s.frames:,.0f} points per scan, {time.perf_counter() - lidar_start:.2f} s"
            )
    print(f"wrote {len(summaries)} sequence(s) to {args.out} in {time.perf_counter() - start:.2f} s")
    return 0
