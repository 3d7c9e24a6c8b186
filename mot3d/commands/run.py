"""`mot3d run`: the whole streaming pipeline on a KITTI-layout dataset, in one command."""

from __future__ import annotations

import sys
from pathlib import Path

from mot3d.verdict import INCOMPLETE_EXIT_CODE
from nodes.detector_replay.settings import DetectorReplayConfig
from nodes.evaluator.settings import EvaluatorNodeConfig
from nodes.tracker.settings import TrackerNodeConfig
from nodes.viewer.settings import ViewerConfig
from pipeline import config as settings
from pipeline import cpu_wakeup

VIEWER_PORT = ViewerConfig().port  # `--viewer` without a port
STAGING = ".partial"  # OUT/.partial/: the outputs while the run is on
RUN_OUTPUTS = (  # what a run writes into OUT (removed at the start of the next run into it)
    "data_0",
    "metrics.json",
    "health.json",
    "run.json",
    "launch.yaml",
    "logs",
    "recording.mcap",
    "ego_trajectory.json",  # mot3d demo's, from the run's poses
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "run",
        help="run the streaming pipeline (replay -> tracker -> evaluator) on a dataset",
        description="Launch the hub, detector_replay, tracker and evaluator nodes on a KITTI-layout dataset and write "
        "OUT/data_0/SSSS.txt (the tracks received over the bus), OUT/metrics.json (the final streamed "
        "metrics, as `mot3d eval --json`), OUT/health.json (each node process's last health message), "
        "OUT/run.json (summary, launcher events and the run's verdict), OUT/launch.yaml, OUT/logs/<node>.log and, "
        "unless --no-record, OUT/recording.mcap (every message of the run; `mot3d record --info`, `mot3d replay`). "
        "While it runs they are in OUT/.partial/; the previous run's outputs in OUT are removed at the start. Exit "
        f"code 0: the run is complete; {INCOMPLETE_EXIT_CODE}: it is not (run.json's verdict says what is missing); "
        "2: bad input; 130 / 143: interrupted by SIGINT / SIGTERM (the outputs and verdict are written).",
    )
    p.add_argument(
        "--data",
        required=True,
        help="dataset folder (label_02/, calib/, detections/<detector>_<Category>/, poses_orbslam3/)",
    )
    p.add_argument(
        "--ego",
        default="none",
        choices=["none", "orbslam3", "kiss-icp"],
        help="ego-motion compensation source: orbslam3 = DIR/poses_orbslam3/ replayed, kiss-icp = LiDAR odometry of "
        "DIR/velodyne/SSSS/NNNNNN.bin by the ego_motion node (default: none)",
    )
    p.add_argument("--seqs", default=None, help="comma-separated sequences (default: all in label_02/)")
    settings.add_argument_from(p, DetectorReplayConfig, "detector")
    settings.add_argument_from(p, TrackerNodeConfig, "categories")
    settings.add_argument_from(p, TrackerNodeConfig, "mode")
    settings.add_argument_from(p, TrackerNodeConfig, "keep_warm_ms")
    settings.add_argument_from(p, EvaluatorNodeConfig, "mode", "--eval-mode")
    settings.add_argument_from(p, EvaluatorNodeConfig, "iou")
    settings.add_argument_from(p, EvaluatorNodeConfig, "threshold")
    settings.add_argument_from(p, DetectorReplayConfig, "rate")
    settings.add_argument_from(p, EvaluatorNodeConfig, "period", "--metrics-period")
    p.add_argument(
        "--external-detector",
        default=None,
        metavar="S",
        help="the detections come from a detector named S outside the run (schemas/README.md section 9): the replay "
        "publishes ground truth but no detections, the run waits for S's token mot/@alive/S, the tracker tracks "
        "mot/*/detections/S and ends on mot/*/eos/S; connect S to --endpoint",
    )
    settings.add_argument_from(p, DetectorReplayConfig, "wait_timeout")
    p.add_argument("--endpoint", default="auto", help="hub endpoint (default: auto = a free port on 127.0.0.1)")
    p.add_argument(
        "--stall-timeout",
        type=float,
        default=120.0,
        help="stop the run (incomplete) when no node made progress for this many seconds (default: 120)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--record", default=None, metavar="FILE", help="MCAP recording of every message (default: OUT/recording.mcap)"
    )
    p.add_argument("--no-record", action="store_true", help="run without the recorder node")
    p.add_argument(
        "--foxglove",
        default=None,
        metavar="FILE",
        help="the recorder also writes a Foxglove-native MCAP copy (the live viewer's channels) to FILE",
    )
    add_viewer_argument(p, "add the viewer node: a live Foxglove WebSocket on ws://127.0.0.1:PORT")
    cpu_wakeup.add_argument(p, "while the pipeline runs")
    p.add_argument(
        "--quiet", action="store_true", help="do not echo the node logs (they are still written to OUT/logs/)"
    )
    p.set_defaults(func=run)


def add_viewer_argument(p, help: str) -> None:
    """`--viewer [PORT]`, as `mot3d run` and `mot3d demo` take it."""
    p.add_argument(
        "--viewer",
        nargs="?",
        type=int,
        const=VIEWER_PORT,
        default=None,
        metavar="PORT",
        help=f"{help} (default port {VIEWER_PORT})",
    )


def run(args) -> int:
    from pathlib import Path

    from mot3d.dataset_run import LIDAR_EGO, RunOptions, summary_line
    from pipeline.errors import InputError
    from pipeline.formats.dataset import KittiLayout, parse_categories
    from pipeline.launcher import handle_stop_signals

    handle_stop_signals()  # SIGTERM (timeout, a container stop) ends the run as Ctrl-C does
    layout = KittiLayout(args.data)
    seqs = layout.resolve_sequences(args.seqs)
    if args.external_detector and args.ego == LIDAR_EGO:
        raise InputError(
            f"--external-detector with --ego {LIDAR_EGO} is not supported: the tracker would end its streams on the "
            "detector's end while the LiDAR poses may still be on their way"
        )
    if args.ego == LIDAR_EGO:
        missing = [s for s in seqs if not layout.velodyne_dir(s).is_dir()]
        if missing:
            raise InputError(
                f"--ego {LIDAR_EGO} needs LiDAR scans: no {layout.velodyne_dir(missing[0])}/ "
                f"(sequences without: {', '.join(missing)})"
            )
    if args.foxglove and args.no_record:
        raise InputError("--foxglove is written by the recorder: it cannot go with --no-record")
    options = RunOptions.for_dataset(
        data=args.data,
        seqs=seqs,
        categories=parse_categories(args.categories) if args.categories else None,
        detector=args.detector,
        ego=args.ego,
        mode=args.mode,
        eval_mode=args.eval_mode,
        iou=args.iou,
        threshold=args.threshold,
        rate=args.rate,
        metrics_period=args.metrics_period,
        endpoint=args.endpoint,
        log_dir=str(Path(args.out) / "logs"),
        record=None if args.no_record else args.record or str(Path(args.out) / "recording.mcap"),
        external_detector=args.external_detector,
        wait_timeout=args.wait_timeout,
        keep_warm_ms=args.keep_warm_ms,
        foxglove=args.foxglove,
        viewer=args.viewer,
        stall_timeout_s=args.stall_timeout,
    )
    out = Path(args.out)
    if options.viewer is not None:
        print(f"mot3d run: live view: {viewer_hint(options.viewer.port)}", flush=True)
    on_start = None
    if args.external_detector:

        def on_start(launcher, collector) -> None:
            print(
                f"mot3d run: waiting up to {options.replay.wait_timeout:.0f} s for the detector "
                f"{args.external_detector} (mot/@alive/{args.external_detector}) on {launcher.endpoint}",
                flush=True,
            )

    with cpu_wakeup.cpu_wakeup_latency(args.cpu_wakeup_latency_us) as request:
        if args.cpu_wakeup_latency_us is not None:
            print(f"mot3d run: CPU wake-up latency request {request}", flush=True)
        result, summary = run_and_write(options, out, echo=not args.quiet, on_start=on_start)
    print(summary_line("mot3d run", summary, len(options.seqs), out))
    return exit_code(result, summary)


def exit_code(result, summary) -> int:
    """0 for a complete run, 128 + the signal for an interrupted one, else INCOMPLETE_EXIT_CODE."""
    if summary.verdict is not None and summary.verdict["complete"]:
        return 0
    if result.launcher.interrupted:
        return result.exit_code
    return INCOMPLETE_EXIT_CODE


def viewer_hint(port: int) -> str:
    from pathlib import Path

    layout = Path(__file__).resolve().parents[2] / "launch" / "foxglove_layout.json"
    return (
        f"in Foxglove, Open connection -> Foxglove WebSocket -> ws://127.0.0.1:{port}; "
        f"Layouts -> Import from file: {layout}"
    )


def run_and_write(options, out: Path, echo: bool = True, on_start=None):
    """Run the pipeline and write OUT/launch.yaml, data_0/, metrics.json, health.json, run.json,
    logs/ and the recording (returns the DatasetRun and the summary, verdict included).

    The outputs of a previous run into OUT are removed first; everything is written into
    OUT/.partial/ and moved into place at the end, run.json last (see
    mot3d.dataset_run.write_outputs for what a full disk does)."""
    from dataclasses import replace

    from mot3d.dataset_run import launch_config, run_dataset, write_outputs
    from pipeline.formats.kitti import write_text_atomic

    out.mkdir(parents=True, exist_ok=True)
    record_to = Path(options.recorder.out) if options.recorder is not None else None
    clear_outputs(out, record_to)
    staging = out / STAGING
    staging.mkdir()
    staged = replace(
        options,
        log_dir=str(staging / "logs"),
        recorder=None if record_to is None else replace(options.recorder, out=str(staging / "recording.mcap")),
    )
    write_errors: list[tuple[str, OSError]] = []
    try:
        write_text_atomic(staging / "launch.yaml", _launch_yaml(launch_config(options)))
    except OSError as exc:
        write_errors.append((str(staging / "launch.yaml"), exc))
    result = run_dataset(staged, echo=echo, on_start=on_start)
    summary = write_outputs(result, staging, options.seqs, write_errors)
    if not (staging / "run.json").exists():
        print(f"mot3d run: cannot write {staging / 'run.json'}", file=sys.stderr)
    _move_into_place(staging, out, record_to)
    return result, summary


def clear_outputs(out: Path, record_to: Path | None) -> None:
    """Remove what an earlier run wrote into OUT (and its --record file), so none of it can be
    taken for this run's."""
    import shutil

    for name in (*RUN_OUTPUTS, STAGING):
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
    if record_to is not None and record_to.is_file():
        record_to.unlink()


def _move_into_place(staging: Path, out: Path, record_to: Path | None) -> None:
    import os
    import shutil

    names = sorted(p.name for p in staging.iterdir())
    for name in [n for n in names if n != "run.json"] + [n for n in names if n == "run.json"]:
        target = record_to if name == "recording.mcap" and record_to is not None else out / name
        try:
            os.replace(staging / name, target)
        except OSError:  # another file system (--record elsewhere)
            shutil.move(str(staging / name), str(target))
    staging.rmdir()


def _launch_yaml(config) -> str:
    import yaml

    return yaml.safe_dump(config.to_dict(), sort_keys=False)
