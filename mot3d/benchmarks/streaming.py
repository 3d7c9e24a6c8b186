"""End-to-end frames/s and detection -> tracks latency of the streaming pipeline, with where the time goes.

Throughput: the shared train split replayed as fast as the reliable subscribers allow, three
classes tracked; frames/s = frames / (last tracks received - first frame published), so process
start-up is excluded. Latency: a replay at 10 Hz; per frame, tracks received on the hub minus
the frame's publish time (the stamp the tracks carry over from the detections). Every run is
traced (each node's `--trace`, pipeline.bus.HopTrace: a few us per message), so the same runs say
per hop where the time goes and what each node costs in CPU per frame. The latency is printed next to its floor on this machine, measured in the same command
right after it: the same path and rate with no work (mot3d/benchmarks/echo.py), and how late a
1 ms sleep wakes up. The LiDAR path: the synthetic scenario with its point clouds through
replay -> ego_motion (KISS-ICP) -> tracker at 10 Hz, scan published -> tracks received next to
the ego_motion node's own median update time. Figures taken while other jobs load the machine
are not comparable: the load average is printed first, with a warning above 1, then the
interpreter (its build moves every figure: Debian's ran the nodes' Python faster than pyenv's),
then the host's phase (mot3d/benchmarks/frame_path.py: the tracker's frame in this process, hot),
again after the runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from dataclasses import dataclass

from nodes.tracker.settings import TrackerNodeConfig
from pipeline import config as settings
from pipeline import cpu_wakeup

TARGET_FPS = 1000.0  # tracking alone (issue 4)
TARGET_FPS_WITH_EVALUATOR = 2500.0
TARGET_P99_MS = 5.0
TARGET_RATIO = 1.5  # pipeline / baseline, at p50 and at p99
TARGET_LIDAR_OVER_EGO_MS = 10.0  # scan -> tracks p50 minus the ego_motion node's median update
OVERSHOOT_PROBE_S = 10.0
QUIET_LOAD = 1.0
LIDAR_OUT = "out/bench-pipeline"  # the synthetic scenario with LiDAR, cached

# (node, hop as HopTrace names it, what it is), in the order a frame goes through them
DETECTION_HOPS = (
    ("detector_replay", "detections.stamp_to_put", "replay: frame stamp -> detections put (its own messages before)"),
    ("tracker", "detections.stamp_to_callback", "stamp -> tracker's zenoh callback (replay put, hub, link)"),
    ("tracker", "detections.callback_to_loop", "tracker: callback -> its loop"),
    ("tracker", "detections.decode", "tracker: decode (typed msgpack + checks)"),
    ("tracker", "detections.work", "tracker: tracking (its categories in one compiled call)"),
    ("tracker", "tracks.encode", "tracker: encode tracks"),
    ("tracker", "tracks.put", "tracker: put tracks"),
    ("tracker", "tracks.stamp_to_put", "stamp -> tracks put (everything up to the hub's link)"),
    ("tracker", "detections.after_output", "(tracker after the put: snapshots; off the path)"),
)
LIDAR_HOPS = (
    ("detector_replay", "point_cloud.stamp_to_put", "replay: frame stamp -> scan put"),
    ("ego_motion", "point_cloud.stamp_to_callback", "stamp -> ego_motion's zenoh callback"),
    ("ego_motion", "point_cloud.callback_to_loop", "ego_motion: callback -> its loop"),
    ("ego_motion", "point_cloud.decode", "ego_motion: decode the scan"),
    ("ego_motion", "point_cloud.work", "ego_motion: KISS-ICP update and pose"),
    ("ego_motion", "ego_pose.put", "ego_motion: put pose"),
    ("tracker", "ego_pose.stamp_to_callback", "stamp -> tracker's callback of the pose"),
    ("tracker", "ego_pose.work", "tracker: tracking the frame the pose completes"),
    ("tracker", "tracks.stamp_to_put", "stamp -> tracks put"),
)


def add_arguments(parser) -> None:
    parser.add_argument(
        "--data", default=None, help="KITTI-layout dataset (default: ../shared/kitti next to the repository)"
    )
    parser.add_argument(
        "--seqs", default=None, help="comma-separated sequences (default: all with labels = the shared train split)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="throughput runs (default: 3; 0 skips them)")
    parser.add_argument(
        "--latency-frames", type=int, default=300, help="frames replayed at 10 Hz for the latency (default: 300 = 30 s)"
    )
    parser.add_argument("--rate", type=float, default=10.0, help="replay rate of the latency run in Hz (default: 10)")
    parser.add_argument(
        "--with-evaluator", action="store_true", help="also run the evaluator node (throughput, latency and LiDAR runs)"
    )
    parser.add_argument(
        "--trace",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="trace every run (each node's --trace, a few us per message): per-hop table of the latency runs, CPU "
        "per frame of each node (default: on)",
    )
    parser.add_argument(
        "--lidar-frames",
        type=int,
        default=200,
        help="frames of the synthetic scenario for the LiDAR path, at --rate (default: 200; 0 skips it)",
    )
    cpu_wakeup.add_argument(parser, "for the whole command (the pipeline and its baseline alike)")
    settings.add_argument_from(parser, TrackerNodeConfig, "keep_warm_ms")
    parser.add_argument(
        "--lidar-out", default=LIDAR_OUT, help=f"folder for the synthetic scenario, cached (default: {LIDAR_OUT})"
    )


def run(args) -> int:
    with cpu_wakeup.cpu_wakeup_latency(args.cpu_wakeup_latency_us) as request:
        return _run(args, request)


def _run(args, wakeup_request: str) -> int:
    from pathlib import Path

    from mot3d.benchmarks import echo, frame_path
    from pipeline.formats.dataset import KittiLayout

    print_load()
    print(
        f"interpreter: {platform.python_implementation()} {platform.python_version()} from {sys.base_prefix} "
        "(the nodes' too; the Makefile's choice: README Dependencies)",
        flush=True,
    )
    print(f"CPU wake-up latency request (--cpu-wakeup-latency-us): {wakeup_request}", flush=True)
    keep_warm_ms = (
        settings.default_of(TrackerNodeConfig, "keep_warm_ms") if args.keep_warm_ms is None else args.keep_warm_ms
    )
    warm = f"every {keep_warm_ms:g} ms before each frame is due" if keep_warm_ms else "off"
    print(f"tracker keep-warm (--keep-warm-ms): {warm}", flush=True)
    data = Path(args.data) if args.data else Path(__file__).resolve().parents[2].parent / "shared" / "kitti"
    layout = KittiLayout(data)
    seqs = layout.resolve_sequences(args.seqs)
    reference = frame_path.reference_payloads(layout, seqs[0])
    print(frame_path.line(reference, seqs[0]), flush=True)
    frames = sum(frames_of(layout, s) for s in seqs)
    latency_seqs = first_sequences(layout, seqs, args.latency_frames)
    runs = [throughput(layout, seqs, args, i) for i in range(args.repeats)]
    paced = paced_run(layout, latency_seqs, args)
    baseline_ms = echo.echo_latency_ms(args.rate, len(paced.latency_ms))
    lidar = lidar_run(args) if args.lidar_frames > 0 else None
    overshoot_ms = echo.sleep_overshoot_ms(OVERSHOOT_PROBE_S)
    reference_after = frame_path.line(reference, seqs[0], " after the runs")

    with_eval = " + evaluator" if args.with_evaluator else ""
    print(f"pipeline (detector_replay -> tracker{with_eval}, 3 classes), {len(seqs)} sequences, {frames} frames:")
    if runs:
        print_throughput(runs, args.with_evaluator)
    print_latency(paced, baseline_ms, args.rate, latency_seqs)
    if args.trace:
        print_hops(paced, DETECTION_HOPS)
    if lidar is not None:
        print_lidar(lidar, args)
    print_overshoot(overshoot_ms)
    print(reference_after)
    print_load("at the end: ")
    return 0


def print_load(when: str = "") -> None:
    load = os.getloadavg()
    print(f"{when}load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)", flush=True)
    if load[0] > QUIET_LOAD:
        print(
            f"  warning: load average above {QUIET_LOAD:g}: other jobs share the machine, so these latency figures are "
            "not comparable with a quiet machine's",
            flush=True,
        )


def frames_of(layout, seq: str) -> int:
    return layout.frame_counts().get(seq) or layout.count_frames(seq)


def first_sequences(layout, seqs: list[str], frames: int) -> list[str]:
    """The first sequences of `seqs` that hold at least `frames` frames together."""
    out, n = [], 0
    for s in seqs:
        if n >= frames:
            break
        out.append(s)
        n += frames_of(layout, s)
    return out


class TimedRun:
    """One pipeline run's tracks: receive times on the hub, stamps, and each node's final health."""

    def __init__(self, result, expected_frames: int):
        import numpy as np

        from pipeline.errors import InputError

        if result.exit_code != 0:
            raise InputError(f"the pipeline failed (exit code {result.exit_code}): {'; '.join(result.launcher.events)}")
        tracks = result.collector.tracks()
        if len(tracks) != expected_frames:
            raise InputError(f"{len(tracks)} tracks messages for {expected_frames} frames")
        self.received_ns = np.array([r[0] for r in result.collector.received["tracks"]], dtype=np.int64)
        self.stamps_ns = np.array([t.header.stamp_ns for t in tracks], dtype=np.int64)
        self.latency_ms = (self.received_ns - self.stamps_ns) / 1e6
        self.health = {node: processes[-1] for node, processes in result.collector.final_health().items()}
        self.final_metrics_ns = result.collector.final_metrics_received_ns()
        gaps = {node: h.gaps for node, h in self.health.items() if h.gaps}
        if gaps:
            raise InputError(f"messages lost on the bus: {gaps}")


def pipeline_run(options, expected_frames: int, sampler: ProcessCpu | None = None) -> TimedRun:
    """`sampler`: samples this process's CPU time (the hub's and the collector's) while the run lasts."""
    from contextlib import nullcontext

    from mot3d.dataset_run import run_dataset

    with sampler or nullcontext():
        result = run_dataset(options, echo=False)
    return TimedRun(result, expected_frames)


class ProcessCpu:
    """This process's CPU time, sampled every PERIOD_S while a `with` block lasts: the hub (the
    router runs in the launcher's process) and the collector, whose CPU no node's trace counts.
    `seconds_between` reads off the CPU time spent between two wall-clock instants of the block
    (linear between samples). Only the flat-out runs take it: its thread would add its wake-ups
    to the latency runs' collector."""

    PERIOD_S = 0.01

    def __init__(self) -> None:
        self.samples: list[tuple[int, float]] = []  # (time.time_ns(), user + system s)
        self._stop = None
        self._thread = None

    def __enter__(self) -> ProcessCpu:
        import threading

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, name="process-cpu", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _sample(self) -> None:
        import time

        while True:
            t = os.times()
            self.samples.append((time.time_ns(), t.user + t.system))
            if self._stop.wait(self.PERIOD_S):
                return

    def seconds_between(self, start_ns: int, end_ns: int) -> float | None:
        """CPU seconds from `start_ns` to `end_ns` (wall clock ns); None outside the samples."""
        import numpy as np

        if len(self.samples) < 2 or not self.samples[0][0] <= start_ns <= end_ns <= self.samples[-1][0]:
            return None
        at, cpu = np.array(self.samples, dtype=float).T
        return float(np.interp(end_ns, at, cpu) - np.interp(start_ns, at, cpu))


def throughput(layout, seqs: list[str], args, i: int) -> tuple[float, RunCpu | None]:
    """One flat-out run's frames/s and, traced, its CPU (also printed per frame)."""
    import tempfile

    from mot3d.dataset_run import RunOptions

    with tempfile.TemporaryDirectory() as tmp:
        options = RunOptions.for_dataset(
            data=str(layout.root),
            seqs=seqs,
            rate=0.0,
            evaluate=args.with_evaluator,
            trace=args.trace,
            keep_warm_ms=args.keep_warm_ms,
            log_dir=f"{tmp}/logs",
        )
        frames = sum(frames_of(layout, s) for s in seqs)
        sampler = ProcessCpu() if args.trace else None
        timed = pipeline_run(options, frames, sampler)
    start_ns, end_ns = timed.stamps_ns.min(), timed.received_ns.max()
    fps = frames / ((end_ns - start_ns) / 1e9)
    hub_s = sampler.seconds_between(start_ns, end_ns) if sampler is not None else None
    nodes_s = node_cpu_s(timed)
    cpu = (
        RunCpu(frames, (end_ns - start_ns) / 1e9, nodes_s, hub_s, os.cpu_count() or 1)
        if hub_s is not None and nodes_s
        else None
    )
    text = cpu.text() if cpu is not None else nodes_text(nodes_s, frames)
    print(f"  run {i + 1}: {fps:,.0f} frames/s" + (f"; CPU per frame: {text}" if text else ""), flush=True)
    if args.with_evaluator:
        print(f"    {evaluator_lag(timed, frames)}", flush=True)
    return fps, cpu


def evaluator_lag(run: TimedRun, frames: int) -> str:
    """When the evaluator's final metrics came, after the last tracks, and the frames/s up to
    them: frames/s counts up to the last tracks, so an evaluator that fell behind (it shares the
    two cores) shows here."""
    if run.final_metrics_ns is None:
        return "the evaluator published no final metrics"
    after_ms = (run.final_metrics_ns - run.received_ns.max()) / 1e6
    evaluator = run.health.get("evaluator")
    seconds = evaluator.extra.get("metrics_s") if evaluator is not None else None
    took = f", {seconds * 1e3:,.0f} ms of it computing them" if seconds is not None else ""
    to_metrics = frames / ((run.final_metrics_ns - run.stamps_ns.min()) / 1e9)
    return f"the evaluator's final metrics {after_ms:,.0f} ms after the last tracks{took} ({to_metrics:,.0f} frames/s up to them)"


def cpu_per_frame(run: TimedRun, frames: int) -> str:
    """ "tracker N us, ..." from the nodes' traces (their CPU time since their first message), or ""."""
    return nodes_text(node_cpu_s(run), frames)


def nodes_text(nodes_s: dict[str, float], frames: int) -> str:
    return ", ".join(f"{node} {seconds / frames * 1e6:,.0f} us" for node, seconds in sorted(nodes_s.items()))


def node_cpu_s(run: TimedRun) -> dict[str, float]:
    return {node: h.extra["trace.cpu_s"] for node, h in run.health.items() if "trace.cpu_s" in h.extra}


BUSY = 0.9  # a share of the cores' time (or of one node's core) at which it bounds a flat-out rate


@dataclass(frozen=True)
class RunCpu:
    """A flat-out run's CPU: each node's (its trace: its CPU time since its first message), the
    hub's and the collector's (this process, `ProcessCpu`), over the run's `wall_s` on `cores`."""

    frames: int
    wall_s: float
    nodes_s: dict[str, float]
    hub_s: float
    cores: int

    def per_frame_us(self, seconds: float) -> float:
        return seconds / self.frames * 1e6

    def total_s(self) -> float:
        return sum(self.nodes_s.values()) + self.hub_s

    def cores_share(self) -> float:
        """Of all the cores' time over the run, the share the processes used."""
        return self.total_s() / (self.wall_s * self.cores)

    def busiest(self) -> str:
        """The node that used the most CPU (its work is one thread's: it can use one core)."""
        return max(self.nodes_s, key=self.nodes_s.get)

    def core_share(self, node: str) -> float:
        return self.nodes_s[node] / self.wall_s

    def text(self) -> str:
        busiest = self.busiest()
        return (
            f"{nodes_text(self.nodes_s, self.frames)}, hub + collector (this process) "
            f"{self.per_frame_us(self.hub_s):,.0f} us; total {self.per_frame_us(self.total_s()):,.0f} us, "
            f"{self.cores_share():.0%} of the {self.cores} cores' time; {busiest} {self.core_share(busiest):.0%} of a core"
        )


def bound_by(runs: list[RunCpu], target_fps: float | None = None) -> str:
    """What bounds the flat-out rate of `runs`: all the cores (busy at least BUSY of their time),
    the busiest node's one core (more than a core's time: its frame-handling thread, with zenoh's
    threads working beside it, so no rate follows from its CPU per frame alone), or neither (the
    hand-offs between the processes); with `target_fps` (a target not met), the CPU per frame it
    would allow."""
    shares = [r.cores_share() for r in runs]
    if min(shares) >= BUSY:
        cores = runs[0].cores
        used = [r.per_frame_us(r.total_s()) for r in runs]
        allows = f" ({target_fps:,.0f} frames/s allows {cores / target_fps * 1e6:,.0f})" if target_fps else ""
        return f"the {cores} cores, busy {span(shares, '{:.0%}')} of the time, at {span(used, '{:,.0f}')} us of CPU per frame{allows}"
    busiest = runs[0].busiest()
    core = [r.core_share(busiest) if r.busiest() == busiest else 0.0 for r in runs]
    if min(core) >= BUSY:
        node_us = [r.per_frame_us(r.nodes_s[busiest]) for r in runs]
        if max(core) > 1.0:  # its threads together: zenoh's beside the one that handles the frames, on the other core
            return (
                f"the {busiest}, busy {span(core, '{:.0%}')} of one core's time (its thread that handles the frames "
                f"flat out, zenoh's threads beside it): {span(node_us, '{:,.0f}')} us of CPU per frame"
            )
        return (
            f"the {busiest}'s one core, busy {span(core, '{:.0%}')} of the time: its {span(node_us, '{:,.0f}')} us "
            f"per frame allow at most {span([1e6 / u for u in node_us], '{:,.0f}')} frames/s"
        )
    return f"neither the cores ({span(shares, '{:.0%}')} busy) nor one node's core: the hand-offs between the processes"


def span(values, fmt: str) -> str:
    """ "low-high" of `values` formatted with `fmt`, or one value when both read the same."""
    low, high = fmt.format(min(values)), fmt.format(max(values))
    return low if low == high else f"{low}-{high}"


def paced_run(layout, seqs: list[str], args) -> TimedRun:
    """The latency run: `seqs` at --rate."""
    import tempfile

    from mot3d.dataset_run import RunOptions

    with tempfile.TemporaryDirectory() as tmp:
        options = RunOptions.for_dataset(
            data=str(layout.root),
            seqs=seqs,
            rate=args.rate,
            evaluate=args.with_evaluator,
            trace=args.trace,
            keep_warm_ms=args.keep_warm_ms,
            log_dir=f"{tmp}/logs",
        )
        return pipeline_run(options, sum(frames_of(layout, s) for s in seqs))


def lidar_run(args) -> TimedRun:
    """The synthetic scenario (synthesised with LiDAR once, cached) through replay -> ego_motion -> tracker."""
    import tempfile
    from pathlib import Path

    from mot3d.commands.demo import synthesise_if_needed
    from mot3d.dataset_run import LIDAR_EGO, RunOptions

    data = Path(args.lidar_out) / "data"
    synthesise_if_needed(data, 0, args.lidar_frames, "default")
    with tempfile.TemporaryDirectory() as tmp:
        options = RunOptions.for_dataset(
            data=str(data),
            seqs=["0000"],
            ego=LIDAR_EGO,
            rate=args.rate,
            evaluate=args.with_evaluator,
            trace=args.trace,
            keep_warm_ms=args.keep_warm_ms,
            log_dir=f"{tmp}/logs",
        )
        return pipeline_run(options, args.lidar_frames)


def print_throughput(runs: list[tuple[float, RunCpu | None]], with_evaluator: bool) -> None:
    import statistics

    median = statistics.median(fps for fps, _ in runs)
    target = TARGET_FPS_WITH_EVALUATOR if with_evaluator else TARGET_FPS
    print(
        f"  end to end, as fast as possible: median {median:,.0f} frames/s over {len(runs)} runs "
        f"(target >= {target:,.0f}{' with the evaluator' if with_evaluator else ''}: {median / target:.2f}x)"
    )
    cpus = [cpu for _, cpu in runs if cpu is not None]
    if len(cpus) == len(runs):
        print(f"    what bounds it: {bound_by(cpus, target if median < target else None)}")


def print_latency(paced: TimedRun, baseline_ms, rate: float, seqs: list[str]) -> None:
    import numpy as np

    latency_ms = paced.latency_ms
    p50, p99 = np.percentile(latency_ms, [50, 99])
    b50, b99 = np.percentile(baseline_ms, [50, 99])
    print(
        f"  detections published -> tracks received at {rate:g} Hz ({len(latency_ms)} frames of {','.join(seqs)}): "
        f"p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {latency_ms.max():.2f} ms (target p99 <= {TARGET_P99_MS:g} ms)"
    )
    print(
        f"  baseline, the same path doing no work (source -> hub -> echo -> hub, {len(baseline_ms)} payloads at "
        f"{rate:g} Hz): p50 {b50:.2f} ms, p99 {b99:.2f} ms, max {baseline_ms.max():.2f} ms"
    )
    print(f"  pipeline / baseline: p50 {p50 / b50:.1f}x, p99 {p99 / b99:.1f}x (target <= {TARGET_RATIO:g}x)")


def print_hops(run: TimedRun, hops) -> None:
    """Per hop, the p50 / p99 the nodes' traces report (HopTrace), in the order a frame goes."""
    print("  where the time goes, per hop (ms, from the nodes' --trace of this run):")
    print(f"    {'hop':<66} {'p50':>7} {'p99':>7} {'max':>7}")
    for node, hop, text in hops:
        extra = run.health[node].extra if node in run.health else {}
        if f"trace.{hop}.p50_ms" not in extra:
            continue
        p50, p99, top = (extra[f"trace.{hop}.{s}_ms"] for s in ("p50", "p99", "max"))
        print(f"    {text:<66} {p50:7.3f} {p99:7.3f} {top:7.2f}")
    import numpy as np

    p50, p99 = np.percentile(run.latency_ms, [50, 99])
    text = "stamp -> tracks received on the hub (end to end, this run)"
    print(f"    {text:<66} {p50:7.3f} {p99:7.3f} {run.latency_ms.max():7.2f}")
    print(f"    CPU per frame, each node since its first message: {cpu_per_frame(run, len(run.latency_ms))}")


def print_lidar(lidar: TimedRun, args) -> None:
    import numpy as np

    p50, p99 = np.percentile(lidar.latency_ms, [50, 99])
    ego = lidar.health["ego_motion"].extra
    update = ego.get("median_latency_ms", float("nan"))
    over = p50 - update
    print(
        f"LiDAR path (synthetic scenario, {args.lidar_frames} frames with point clouds at {args.rate:g} Hz, "
        f"replay -> ego_motion (KISS-ICP) -> tracker{' + evaluator' if args.with_evaluator else ''}):"
    )
    print(
        f"  scan published -> tracks received: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {lidar.latency_ms.max():.2f} ms; "
        f"the ego_motion node's own update: median {update:.2f} ms"
    )
    print(
        f"  scan -> tracks p50 minus the ego_motion update median: {over:.2f} ms "
        f"(target <= {TARGET_LIDAR_OVER_EGO_MS:g} ms: {'met' if over <= TARGET_LIDAR_OVER_EGO_MS else 'NOT met'})"
    )
    if args.trace:
        print_hops(lidar, LIDAR_HOPS)


def print_overshoot(overshoot_ms) -> None:
    import numpy as np

    late = overshoot_ms > TARGET_P99_MS
    print(
        f"this machine: time.sleep(1 ms) returned more than {TARGET_P99_MS:g} ms late {late.sum()} times in "
        f"{OVERSHOOT_PROBE_S:g} s ({late.mean():.2%} of {len(overshoot_ms):,} sleeps; "
        f"p99.9 {np.percentile(overshoot_ms, 99.9):.1f} ms, max {overshoot_ms.max():.1f} ms)"
    )
