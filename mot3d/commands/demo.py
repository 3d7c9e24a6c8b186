"""`mot3d demo`: the project's main job on its embedded default data — the synthetic scenario,
point clouds included, through the whole multi-process pipeline."""

from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from mot3d.commands.run import add_viewer_argument

if TYPE_CHECKING:  # the monitor's state loads the codecs (numpy): not when the parser is built
    from mot3d.monitor_view import MonitorSnapshot

SYNTH_STAMP = ".mot3d-synth.json"
DEMO_FRAMES = 200  # 20 s of the drive (the straight, the 90-degree turn, the crosswalk): `make demo` well under 2 min
REPLAY_RATE = (
    10.0  # frames/s: the LiDAR's rate, as live (flat out, the 2.4 MB scans back up through the recorder and the hub)
)
PROGRESS_PERIOD_S = 2.0  # between the monitor's lines when the output is not a terminal
WARNINGS_SHOWN = 8


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="synthesise the embedded scenario with LiDAR (cached) and run the whole pipeline on it",
        description="Synthesises the scenario with its 64-beam LiDAR (cached in OUT/data, regenerated when the "
        "settings change), launches replay (with point clouds) -> ego_motion (KISS-ICP) -> tracker -> "
        "evaluator -> recorder over a Zenoh hub, shows the live monitor, and ends with the metrics, the "
        "ego trajectory error against the simulated ground truth and where everything was written. "
        "No downloads.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default: 0)")
    p.add_argument(
        "--frames", type=int, default=DEMO_FRAMES, help=f"frames of the scenario at 10 Hz (default: {DEMO_FRAMES})"
    )
    p.add_argument(
        "--scene",
        default="default",
        choices=["default", "corridor"],
        help="default: the town drive; corridor: one long wall beside empty space, where LiDAR odometry degenerates",
    )
    add_viewer_argument(p, "also serve a live Foxglove view on ws://127.0.0.1:PORT; the address is printed")
    p.set_defaults(func=run)


def synthesise_if_needed(data: Path, seed: int, frames: int, scene: str) -> None:
    from mot3d.cli import main

    wanted = {"seed": seed, "frames": frames, "scene": scene, "lidar": True}
    stamp = data / SYNTH_STAMP
    if stamp.is_file() and json.loads(stamp.read_text()) == wanted:
        print(f"[demo] synthetic scenario (with LiDAR) cached in {data}")
        return
    argv = ["synth", "--out", str(data), "--seed", str(seed), "--frames", str(frames), "--scene", scene, "--lidar"]
    print(f"[demo] mot3d {' '.join(argv)}")
    if main(argv) != 0:
        raise SystemExit("mot3d demo: synth failed")
    stamp.write_text(json.dumps(wanted))


def run(args) -> int:
    from mot3d.commands.run import run_and_write, viewer_hint
    from mot3d.dataset_run import LIDAR_EGO, RunOptions
    from pipeline.errors import InputError

    if args.frames < 2:
        raise InputError(f"--frames must be at least 2, got {args.frames}")
    out = Path(args.out)
    data = out / "data"
    synthesise_if_needed(data, args.seed, args.frames, args.scene)
    options = RunOptions.for_dataset(
        data=str(data),
        seqs=["0000"],
        ego=LIDAR_EGO,
        rate=REPLAY_RATE,
        log_dir=str(out / "logs"),
        record=str(out / "recording.mcap"),
        viewer=args.viewer,
    )
    print(
        f"[demo] mot3d run --data {data} --ego {LIDAR_EGO} --rate {REPLAY_RATE:g} --out {out}: detector_replay (with point clouds) -> ego_motion -> "
        "tracker -> evaluator -> recorder"
    )
    if args.viewer is not None:
        print(f"[demo] live view: {viewer_hint(args.viewer)}", flush=True)
    shutil.rmtree(out / "logs", ignore_errors=True)  # the launcher appends: keep only this run's warnings
    view = LiveView(sys.stdout.isatty())
    start = time.monotonic()
    result, summary = run_and_write(
        options, out, echo=False, on_start=lambda launcher, _: view.start(launcher.endpoint)
    )
    view.stop()
    print(f"[demo] pipeline finished in {time.monotonic() - start:.1f} s (launcher exit code {result.exit_code})")
    print_warnings(out / "logs")
    if not summary.final_metrics:
        print(f"mot3d demo: no final metrics arrived; see {out / 'logs'}", file=sys.stderr)
        return result.exit_code or 1
    print_metrics(json.loads((out / "metrics.json").read_text()))
    print_ego_error(result.collector.poses(), data, result.collector.final_health(), out)
    print(
        f"[demo] outputs in {out}: tracks {out / 'data_0'}, metrics {out / 'metrics.json'}, recording {out / 'recording.mcap'} "
        f"(`mot3d record --info`, `mot3d replay`, `mot3d record --export-foxglove` for Foxglove), node logs {out / 'logs'}, health {out / 'health.json'}, run summary {out / 'run.json'}, ego trajectory {out / 'ego_trajectory.json'}"
    )
    print(
        "[demo] next: the same on KITTI tracking data (laid out like ../shared/kitti, the velodyne scans in DIR/velodyne/SSSS/; "
        'see the README\'s "KITTI LiDAR input"):\n'
        "         mot3d run --data DIR --ego kiss-icp --out OUT      # or --ego orbslam3 with DIR/poses_orbslam3/\n"
        "         mot3d monitor                                     # in another terminal, while it runs"
    )
    return result.exit_code


class LiveView:
    """The live monitor (mot3d/monitor_view.py) in a thread while the pipeline runs: rich's live view
    on a terminal, a progress line every PROGRESS_PERIOD_S otherwise."""

    def __init__(self, interactive: bool):
        self.interactive = interactive
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, endpoint: str) -> None:
        self._thread = threading.Thread(target=self._run, args=(endpoint,), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _run(self, endpoint: str) -> None:
        from rich.live import Live

        from mot3d.commands.monitor import BusFeed, connect
        from mot3d.monitor_view import MonitorState, render

        session = connect(endpoint, timeout=30.0)
        state, feed = MonitorState(), BusFeed(session, None)
        try:
            if self.interactive:
                with Live(render(state.snapshot()), refresh_per_second=2, screen=False) as live:
                    while not self._stop.is_set():
                        feed.pump(state, 0.5)
                        live.update(render(state.snapshot()))
            else:
                while not self._stop.is_set():
                    feed.pump(state, PROGRESS_PERIOD_S)
                    print(progress_line(state.snapshot()), flush=True)
        finally:
            feed.close()
            session.close()


def progress_line(snapshot: MonitorSnapshot) -> str:
    streams = []
    for name, s in snapshot.streams.items():
        latency = "-" if s.latency_p50_ms is None else f"{s.latency_p50_ms:.0f} ms"
        streams.append(
            f"stream {name}: {s.frames_evaluated or 0} frames evaluated, {s.fps:.1f} frames/s, latency p50 {latency}"
        )
    metrics = next((m for label, m in snapshot.metrics.items() if "/" not in label), None)
    scores = (
        ", ".join(f"{c} {100 * v['sAMOTA']:.1f}" for c, v in metrics.classes.items() if v.get("sAMOTA") is not None)
        if metrics
        else ""
    )
    alive = sum(n.alive for n in snapshot.nodes.values())
    return (
        f"[monitor] {'; '.join(streams) or 'waiting for tracks'}"
        + (f" | sAMOTA {scores}" if scores else "")
        + f" | nodes alive {alive}/{len(snapshot.nodes)}"
    )


def print_warnings(log_dir: Path) -> None:
    """The nodes' warnings (e.g. unreliable poses), which the live view does not show."""
    lines = [
        f"[{path.stem}] {line.split(' WARNING ', 1)[1]}"
        for path in sorted(log_dir.glob("*.log"))
        for line in path.read_text().splitlines()
        if " WARNING " in line
    ]
    for line in lines[:WARNINGS_SHOWN]:
        print(f"[demo] warning {line}")
    if len(lines) > WARNINGS_SHOWN:
        print(f"[demo] ... {len(lines) - WARNINGS_SHOWN} more warnings in {log_dir}")


def print_metrics(classes: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    from nodes.evaluator.report import format_value

    keys = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG")
    table = Table(title="tracking (KITTI 3D MOT evaluation, 3D IoU >= 0.25, fractions in %)", title_justify="left")
    table.add_column("class")
    for key in keys:
        table.add_column(key, justify="right")
    for name, values in classes.items():
        if name == "verdict":  # mot3d run's account of the run, not a class
            continue
        table.add_row(name, *[format_value(k, values.get(k)) for k in keys])
    console = Console()
    console.width = max(console.width, 100)
    console.print(table)


def print_ego_error(poses: list, data: Path, health: dict, out: Path) -> None:
    """KISS-ICP's trajectory against the simulated truth, and what the ego node flagged; the same
    as data in OUT/ego_trajectory.json."""
    from dataclasses import asdict

    from mot3d.dataset_run import EGO_MOTION
    from nodes.ego_motion.odometry_metrics import describe, trajectory_metrics
    from pipeline.formats import kitti

    by_frame = {p.header.frame: p for p in poses if p.header.source == EGO_MOTION}
    frames = sorted(by_frame)
    truth = kitti.camera_poses_to_ego(kitti.read_poses(data / "poses_orbslam3" / "0000.txt"))
    report = {"poses": len(frames), "complete": len(frames) >= 2 and frames == list(range(len(frames)))}
    if not report["complete"]:
        (out / "ego_trajectory.json").write_text(json.dumps(report, indent=2) + "\n")
        print(f"[demo] ego trajectory: {len(frames)} KISS-ICP poses arrived, not a complete trajectory")
        return
    print(
        f"[demo] ego trajectory (KISS-ICP from the simulated LiDAR, {len(frames)} poses, against the simulated ground truth):"
    )
    metrics = trajectory_metrics([by_frame[f].matrix for f in frames], truth[: len(frames)])
    for line in describe(metrics):
        print(f"         {line}")
    flagged = [f for f in frames if not by_frame[f].valid]
    first_reliable = next((f for f in frames if by_frame[f].valid), len(frames))
    bridged = sum(int(h.extra.get("unreliable_poses", 0)) for h in health.get("tracker", [])) - first_reliable
    report.update(metrics=asdict(metrics), unreliable_frames=flagged, first_reliable_frame=first_reliable)
    report["bridged_by_the_tracker"] = bridged if flagged else 0
    (out / "ego_trajectory.json").write_text(json.dumps(report, indent=2) + "\n")
    if not flagged:
        print("[demo] the ego_motion node marked every pose reliable (its checks: translation observability, jumps)")
        return
    print(
        f"[demo] the ego_motion node flagged {len(flagged)} of {len(frames)} poses UNRELIABLE (first at frame {flagged[0]}: "
        f"degenerate geometry or a jump). The tracker kept running: {first_reliable} frame(s) before the first reliable pose "
        f"without ego compensation, {bridged} later one(s) bridged at constant ego velocity. The trajectory error above "
        "includes the unreliable poses."
    )
