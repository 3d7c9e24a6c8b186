"""A fleet of concurrent streams at 10 Hz: per-stream latency, and how many streams hold p99 < 100 ms.

N streams are the train sequences replayed under distinct names (`s000`, `s001`, ...; repeated
to reach N, cut to --frames frames: mot3d/stream_data.py), all at once (`detector_replay
--interleave`): frame f of every stream at f / rate. Per stream, the latency of each frame is the
tracks' receive time on the hub minus the detections' publish time; a configuration holds N when
the worst stream's p99 stays under --target-ms (every stream, not the pooled frames: a fleet is
as good as its worst vehicle; with --frames 100, a stream's p99 is about its second-worst frame). N grows through --streams until it fails.
Configurations: `1` = one tracker, `2` = two tracker replicas splitting the streams (alternately),
both on this machine's loopback; `hosts` = the same two replicas on two network-namespace hosts
(replay + tracker_0 on the first, tracker_1 on the second; plain TCP, needs root). No evaluator
or recorder: this times the detections -> tracks path. The machine is shared: the load average is
printed with the figures.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TRAIN = "0000,0002,0003,0004,0005,0007,0009,0011,0017,0020"


def add_arguments(parser) -> None:
    parser.add_argument("--data", default=None, help="KITTI-layout dataset (default: ../shared/kitti)")
    parser.add_argument("--seqs", default=TRAIN, help="sequences the streams are made of (default: the train split)")
    parser.add_argument("--streams", default="4,8,16,32,64", help="stream counts to try, ascending (default: 4,...,64)")
    parser.add_argument("--frames", type=int, default=150, help="frames per stream (default: 150 = 15 s at 10 Hz)")
    parser.add_argument("--rate", type=float, default=10.0, help="frames per second per stream (default: 10)")
    parser.add_argument(
        "--configs", default="1,2,hosts", help="1 (one tracker), 2 (two replicas), hosts (default: all)"
    )
    parser.add_argument("--target-ms", type=float, default=100.0, help="p99 latency a stream must hold (default: 100)")
    parser.add_argument("--out", default=None, help="work folder (default: a temporary one)")


def shards(names: list[str], replicas: int) -> tuple[str, ...]:
    return tuple(",".join(names[i::replicas]) for i in range(replicas))


def measure_local(data: Path, names: list[str], replicas: int, rate: float) -> tuple[dict, dict]:
    """(per stream, all frames) latency p50 / p99 / max in ms of one run on loopback."""
    from dataclasses import replace

    from mot3d.dataset_run import RunOptions, latency_stats, run_dataset

    options = RunOptions.for_dataset(
        str(data), names, evaluate=False, rate=rate, tracker_shards=shards(names, replicas) if replicas > 1 else ()
    )
    options = replace(options, replay=replace(options.replay, interleave=True))
    result = run_dataset(options, echo=False)
    if result.exit_code != 0:
        raise RuntimeError(f"the fleet run failed: {'; '.join(result.launcher.events[-3:])}")
    latencies = result.collector.tracks_latencies()
    return {s: latency_stats(v) for s, v in latencies.items()}, result.collector.tracks_latency_ms()


def measure_hosts(data: Path, names: list[str], rate: float, work: Path) -> tuple[dict, dict]:
    """As measure_local, with tracker_0 beside the replay and tracker_1 on a second namespace host."""
    import yaml

    from mot3d.netns import Namespaces

    work.mkdir(parents=True, exist_ok=True)
    with Namespaces(["a", "b"]) as ns:
        a, b = ns.addresses["a"], ns.addresses["b"]
        share = shards(names, 2)
        launch = {
            "hosts": {"a": a, "b": b},
            "lease_s": 3,
            "log_dir": str(work / "logs"),
            "nodes": [
                {"name": f"tracker_{i}", "node": "tracker", "host": host, "args": {"streams": share[i]}}
                for i, host in enumerate(("a", "b"))
            ]
            + [
                {
                    "name": "detector_replay",
                    "node": "detector_replay",
                    "host": "a",
                    "max_restarts": 0,
                    "args": {
                        "data": str(data),
                        "seqs": ",".join(names),
                        "rate": rate,
                        "interleave": True,
                        "wait_for": "tracker_0,tracker_1",
                    },
                }
            ],
        }
        path = work / "fleet_hosts.yaml"
        path.write_text(yaml.safe_dump(launch, sort_keys=False))
        cli = [sys.executable, "-m", "mot3d.cli", "launch", str(path), "--host"]
        second = subprocess.Popen(ns.command("b", [*cli, "b"]), cwd=REPO, stdout=subprocess.DEVNULL)
        first = subprocess.run(
            ns.command("a", [*cli, "a", "--out", str(work / "out")]), cwd=REPO, capture_output=True, text=True
        )
        second.wait(timeout=60)
        if first.returncode != 0:
            raise RuntimeError(f"the two-host fleet run failed: {first.stdout[-500:]}")
    summary = json.loads((work / "out" / "run.json").read_text())
    return summary["tracks_latency_ms_by_stream"], summary["tracks_latency_ms"]


def summary(per_stream: dict) -> tuple[float, float]:
    """(median of the streams' p50, worst stream's p99) in ms."""
    import numpy as np

    return float(np.median([s["p50"] for s in per_stream.values()])), float(max(s["p99"] for s in per_stream.values()))


def run(args) -> int:
    from mot3d.netns import have_root
    from mot3d.stream_data import renamed_dataset, stream_names
    from pipeline.formats.dataset import KittiLayout

    data = Path(args.data or REPO.parent / "shared" / "kitti")
    seqs = KittiLayout(data).resolve_sequences(args.seqs)
    counts = [int(n) for n in args.streams.split(",")]
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="mot3d-fleet-"))
    load = os.getloadavg()[0]
    print(f"fleet: {args.frames} frames per stream at {args.rate:g} Hz; load average {load:.2f} at the start (2 cores)")
    if load > 1.0:
        print("  (the machine is busy: latencies include other jobs' load)")
    largest: dict[str, int] = {}
    for config in configs:
        if config == "hosts" and not have_root()[0]:
            print(f"  hosts: skipped: {have_root()[1]}")
            continue
        largest[config] = 0
        for n in counts:
            names = stream_names(seqs, n)
            folder = work / f"data_{n}"
            if not folder.is_dir():
                renamed_dataset(data, folder, names, frames=args.frames)
            started = time.monotonic()
            if config == "hosts":
                per_stream, pooled = measure_hosts(folder, list(names), args.rate, work / f"hosts_{n}")
            else:
                per_stream, pooled = measure_local(folder, list(names), int(config), args.rate)
            p50, p99 = summary(per_stream)
            held = p99 < args.target_ms and len(per_stream) == n
            label = {"1": "1 tracker", "2": "2 replicas", "hosts": "2 replicas on 2 hosts"}[config]
            print(
                f"  {label:22s} N={n:3d}: p50 {p50:7.2f} ms (median stream), p99 {p99:8.2f} ms (worst stream; "
                f"{pooled['p99']:.2f} over all frames) "
                f"{'holds' if held else 'FAILS'} < {args.target_ms:g} ms  [{time.monotonic() - started:.0f} s, "
                f"load {os.getloadavg()[0]:.2f}]",
                flush=True,
            )
            if not held:
                break
            largest[config] = n
    for config, n in largest.items():
        print(f"largest N with p99 < {args.target_ms:g} ms, {config}: {n or 'none'} (of {args.streams})")
    return 0
