"""End-to-end frames/s and detection -> tracks latency of the streaming pipeline.

Throughput: the shared train split replayed as fast as the reliable subscribers allow, three
classes tracked; frames/s = frames / (last tracks received - first frame published), so process
start-up is excluded. Latency: a replay at 10 Hz; per frame, tracks received on the hub minus
the frame's publish time (the stamp the tracks carry over from the detections). Medians of
--repeats runs; the machine is shared, so expect noise. The latency is printed next to its floor
on this machine, measured right after it: the same path and rate with no work
(mot3d/benchmarks/echo.py), and how late a 1 ms sleep wakes up.
"""

from __future__ import annotations

TARGET_FPS = 1000.0
TARGET_P99_MS = 5.0
OVERSHOOT_PROBE_S = 10.0


def add_arguments(parser) -> None:
    parser.add_argument(
        "--data", default=None, help="KITTI-layout dataset (default: ../shared/kitti next to the repository)"
    )
    parser.add_argument(
        "--seqs", default=None, help="comma-separated sequences (default: all with labels = the shared train split)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="throughput runs (default: 3)")
    parser.add_argument(
        "--latency-frames", type=int, default=300, help="frames replayed at 10 Hz for the latency (default: 300 = 30 s)"
    )
    parser.add_argument("--rate", type=float, default=10.0, help="replay rate of the latency run in Hz (default: 10)")
    parser.add_argument(
        "--with-evaluator", action="store_true", help="also run the evaluator node in the throughput runs"
    )


def run(args) -> int:
    import statistics
    import tempfile
    from pathlib import Path

    import numpy as np

    from mot3d.benchmarks import echo
    from mot3d.dataset_run import RunOptions, run_dataset
    from pipeline.errors import InputError
    from pipeline.formats.dataset import KittiLayout

    data = Path(args.data) if args.data else Path(__file__).resolve().parents[2].parent / "shared" / "kitti"
    layout = KittiLayout(data)
    seqs = layout.resolve_sequences(args.seqs)
    counts = layout.frame_counts()
    frames = sum(counts.get(s) or layout.count_frames(s) for s in seqs)

    def timed(options: RunOptions):
        result = run_dataset(options, echo=False)
        if result.exit_code != 0:
            raise InputError(f"the pipeline failed (exit code {result.exit_code}): {'; '.join(result.launcher.events)}")
        received = result.collector.received["tracks"]
        tracks = result.collector.tracks()
        if len(tracks) != frames_of(options):
            raise InputError(f"{len(tracks)} tracks messages for {frames_of(options)} frames")
        recv = np.array([r[0] for r in received], dtype=np.int64)
        stamps = np.array([t.header.stamp_ns for t in tracks], dtype=np.int64)
        return recv, stamps

    def frames_of(options: RunOptions) -> int:
        return sum(counts.get(s) or layout.count_frames(s) for s in options.seqs)

    with tempfile.TemporaryDirectory() as tmp:
        fps = []
        for i in range(args.repeats):
            options = RunOptions.for_dataset(
                data=str(data), seqs=seqs, rate=0.0, evaluate=args.with_evaluator, log_dir=f"{tmp}/fast{i}"
            )
            recv, stamps = timed(options)
            fps.append(frames / ((recv.max() - stamps.min()) / 1e9))
            print(f"  run {i + 1}: {fps[-1]:,.0f} frames/s", flush=True)

        latency_seqs, n = [], 0
        for s in seqs:
            if n >= args.latency_frames:
                break
            latency_seqs.append(s)
            n += counts.get(s) or layout.count_frames(s)
        options = RunOptions.for_dataset(
            data=str(data), seqs=latency_seqs, rate=args.rate, evaluate=False, log_dir=f"{tmp}/paced"
        )
        recv, stamps = timed(options)
        latency_ms = (recv - stamps) / 1e6
    baseline_ms = echo.echo_latency_ms(args.rate, len(latency_ms))
    overshoot_ms = echo.sleep_overshoot_ms(OVERSHOOT_PROBE_S)

    median_fps = statistics.median(fps)
    p50, p99 = np.percentile(latency_ms, [50, 99])
    with_eval = " + evaluator" if args.with_evaluator else ""
    print(f"pipeline (detector_replay -> tracker{with_eval}, 3 classes), {len(seqs)} sequences, {frames} frames:")
    print(
        f"  end to end, as fast as possible: median {median_fps:,.0f} frames/s over {args.repeats} runs "
        f"(target >= {TARGET_FPS:,.0f}: {median_fps / TARGET_FPS:.2f}x)"
    )
    print(
        f"  detections published -> tracks received at {args.rate:g} Hz ({len(latency_ms)} frames of {','.join(latency_seqs)}): "
        f"p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {latency_ms.max():.2f} ms (target p99 <= {TARGET_P99_MS:g} ms)"
    )
    b50, b99 = np.percentile(baseline_ms, [50, 99])
    print(
        f"  baseline, the same path doing no work (source -> hub -> echo -> hub, {len(baseline_ms)} payloads at {args.rate:g} Hz): "
        f"p50 {b50:.2f} ms, p99 {b99:.2f} ms, max {baseline_ms.max():.2f} ms; pipeline / baseline: p50 {p50 / b50:.1f}x, p99 {p99 / b99:.1f}x"
    )
    late = overshoot_ms > TARGET_P99_MS
    print(
        f"  this machine: time.sleep(1 ms) returned more than {TARGET_P99_MS:g} ms late {late.sum()} times in {OVERSHOOT_PROBE_S:g} s "
        f"({late.mean():.2%} of {len(overshoot_ms):,} sleeps; p99.9 {np.percentile(overshoot_ms, 99.9):.1f} ms, max {overshoot_ms.max():.1f} ms)"
    )
    return 0
