"""Recorder throughput (MB/s, messages/s) on the train split replayed as fast as possible, with point clouds.

Per frame of every sequence this publishes the frame's detections (from the dataset) and a point
cloud (its velodyne scan when DIR/velodyne/<seq>/ has one, else a synthetic cloud of --points
points) with RELIABLE + BLOCK delivery, through a hub in this process, to a real recorder
process; back-pressure makes the publishing go at the recorder's pace. A run's time is from the
first message published to the recorder's receive time of the last one (the recorder writes each
message as it takes it from its inbox of at most 128 messages). It then checks that nothing was
lost (every published message recorded, sequence numbers complete) and prints the median
over --repeats runs, next to a baseline: writing the same payloads with plain file writes.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "kitti"


def add_arguments(p) -> None:
    p.add_argument("--data", default=str(DEFAULT_DATA), help=f"KITTI-layout dataset (default: {DEFAULT_DATA})")
    p.add_argument("--detector", default="pointrcnn")
    p.add_argument("--seqs", default=None, help="comma-separated sequences (default: all)")
    p.add_argument(
        "--points",
        type=int,
        default=120_000,
        help="points per synthetic cloud when there is no LiDAR data (default: 120000)",
    )
    p.add_argument(
        "--rate", type=float, default=0.0, help="frames/s to publish at; 0 = as fast as possible (default: 0)"
    )
    p.add_argument(
        "--compression",
        default="none",
        choices=["none", "lz4", "zstd"],
        help="recorder chunk compression (default: none)",
    )
    p.add_argument("--repeats", type=int, default=3, help="timed runs (default: 3)")
    p.add_argument(
        "--out",
        default=None,
        help="folder for the recordings (default: a temporary folder; each run's file is deleted)",
    )


def run(args) -> int:
    import tempfile

    from pipeline.formats.dataset import CATEGORIES, KittiLayout

    layout = KittiLayout(args.data)
    seqs = layout.resolve_sequences(args.seqs)
    frames = load_frames(layout, seqs, args.detector, list(CATEGORIES), args.points)
    n_frames = sum(len(f) for f in frames.values())
    lidar = any(layout.velodyne_dir(s).is_dir() for s in seqs)
    print(
        f"mot3d bench record: {len(seqs)} sequences, {n_frames} frames, detections + "
        f"{'velodyne scans' if lidar else f'synthetic {args.points:,}-point clouds'} per frame, "
        f"{'as fast as possible' if args.rate <= 0 else f'{args.rate:g} frames/s'}, compression {args.compression}, "
        f"median of {args.repeats} runs"
    )
    results, baselines = [], []
    with tempfile.TemporaryDirectory(dir=args.out) as tmp:
        for i in range(args.repeats):
            path = Path(tmp) / f"bench{i}.mcap"
            results.append(timed_run(frames, path, args.rate, args.compression))
            path.unlink(missing_ok=True)
            baselines.append(baseline_write(frames, Path(tmp) / "baseline.bin"))
    messages, size = results[0][1], results[0][2]
    seconds = statistics.median(r[0] for r in results)
    base = statistics.median(baselines)
    print(f"{'':<22} {'median s':>9} {'MB/s':>8} {'messages/s':>11}")
    print(f"{'recorder (bus -> MCAP)':<22} {seconds:>9.2f} {size / 1e6 / seconds:>8.0f} {messages / seconds:>11,.0f}")
    print(f"{'plain file writes':<22} {base:>9.2f} {size / 1e6 / base:>8.0f} {messages / base:>11,.0f}")
    lost = [r[3] for r in results]
    print(
        f"{messages:,} messages, {size / 1e6:,.0f} MB per run; messages lost or duplicated per run: {', '.join(map(str, lost))}; "
        f"recorder speed / plain-write speed: {base / seconds:.2f}"
    )
    return 1 if any(lost) else 0


def load_frames(layout, seqs: list[str], detector: str, categories: list[str], points: int) -> dict[str, list]:
    """Per sequence, per frame: (detections fields, point cloud (N, 4) float32)."""
    import numpy as np

    from pipeline.formats.dataset import read_detection_frames
    from pipeline.formats.velodyne import read_scan

    counts = layout.frame_counts()
    synthetic = np.random.default_rng(0).normal(0.0, 20.0, (points, 4)).astype(np.float32)
    out = {}
    for seq in seqs:
        detections = read_detection_frames(
            layout, seq, detector, categories, counts.get(seq) or layout.count_frames(seq)
        )
        velodyne = layout.velodyne_dir(seq)
        rows = []
        for f, dets in enumerate(detections):
            fields = dict(boxes=dets.boxes, scores=dets.scores, classes=dets.classes)
            scan = velodyne / f"{f:06d}.bin"
            rows.append((fields, read_scan(scan)[0] if scan.is_file() else synthetic))
        out[seq] = rows
    return out


def timed_run(frames: dict[str, list], path: Path, rate: float, compression: str) -> tuple[float, int, int, int]:
    """(seconds, messages, bytes, messages lost) of one recorded run. A recording with a loss or
    a sequence anomaly is kept for inspection (its path is printed)."""
    import shutil
    import signal
    import subprocess
    import sys
    import tempfile

    from pipeline import bus, codecs
    from pipeline.mcap_io import summarize

    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nodes.recorder",
            "--out",
            str(path),
            "--endpoint",
            endpoint,
            "--keys",
            "mot/**",
            "--compression",
            compression,
        ],
        stdout=subprocess.DEVNULL,
    )
    session = bus.open_client(endpoint)
    recorded = [0]

    def on_health(sample) -> None:
        recorded[0] = int(codecs.decode(codecs.Health, sample.payload.to_bytes()).extra.get("recorded_messages", 0))

    health = session.declare_subscriber(f"{bus.HEALTH_PREFIX}/recorder", on_health)
    try:
        probe = bus.BusNode("bench_record", session=session)
        probe.wait_for(["recorder"], 60)
        publishers: dict[str, bus.Publisher] = {}
        sent: dict[str, int] = {}
        size = 0
        start = time.perf_counter()
        start_ns = time.time_ns()
        for seq, rows in frames.items():
            for f, (fields, cloud) in enumerate(rows):
                if rate > 0:
                    delay = start + sum(sent.values()) / 2 / rate - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                stamp = time.time_ns()
                for key, message in (
                    (
                        bus.points_key(seq),
                        codecs.PointCloud(probe.header(codecs.PointCloud, seq, f, stamp, "velodyne"), cloud),
                    ),
                    (
                        bus.detections_key(seq, "bench"),
                        codecs.Detections(probe.header(codecs.Detections, seq, f, stamp, source="bench"), **fields),
                    ),
                ):
                    publisher = publishers.get(key) or publishers.setdefault(
                        key, bus.Publisher(session, key, reliable=True)
                    )
                    size += len(publisher.put(message))
                    sent[key] = sent.get(key, 0) + 1
        # stay on the bus until the recorder reports (health, once a second) it wrote everything:
        # closing the session earlier would lose what still waits behind the recorder
        last, last_change = recorded[0], time.monotonic()
        while recorded[0] < sum(sent.values()) and recorder.poll() is None and time.monotonic() - last_change < 10:
            time.sleep(0.05)
            if recorded[0] != last:
                last, last_change = recorded[0], time.monotonic()
        recorder.send_signal(signal.SIGTERM)
        recorder.wait(120)
    finally:
        if recorder.poll() is None:
            recorder.kill()
        health.undeclare()
        probe.close()
        hub.close()
    summary = summarize(path)
    seconds = (summary.end_ns - start_ns) / 1e9
    lost = {key: n - (summary.channels[key].messages if key in summary.channels else 0) for key, n in sent.items()}
    incomplete = {key: p for (key, _), p in summary.publishers.items() if not p.complete}
    if any(lost.values()) or incomplete or summary.truncated:
        kept = Path(tempfile.gettempdir()) / "mot3d-bench-record-failed.mcap"
        shutil.move(path, kept)
        print(
            f"  INCOMPLETE recording (kept as {kept}): lost { ({k: v for k, v in lost.items() if v}) }, "
            f"sequence anomalies {incomplete}"
        )
    return (
        seconds,
        sum(sent.values()),
        size,
        sum(lost.values()) + sum(p.missing + p.duplicates for p in incomplete.values()),
    )


def baseline_write(frames: dict[str, list], path: Path) -> float:
    """Seconds spent in plain buffered file writes of the same payloads (encoding not counted)."""
    from pipeline import codecs

    seconds = 0.0
    with open(path, "wb") as out:
        for seq, rows in frames.items():
            for f, (fields, cloud) in enumerate(rows):
                cloud_header = codecs.Header(codecs.PointCloud.SCHEMA, 1, seq, f, 0, f, "bench", "velodyne")
                dets_header = codecs.Header(codecs.Detections.SCHEMA, 1, seq, f, 0, f, "bench", "ego")
                payloads = (
                    codecs.encode(codecs.PointCloud(cloud_header, cloud)),
                    codecs.encode(codecs.Detections(dets_header, **fields)),
                )
                start = time.perf_counter()
                for payload in payloads:
                    out.write(payload)
                seconds += time.perf_counter() - start
        start = time.perf_counter()
    seconds += time.perf_counter() - start  # the close flushes the last buffer
    path.unlink()
    return seconds
