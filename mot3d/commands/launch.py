"""`mot3d launch CONFIG.yaml`: run the hub and the nodes of a launch file (see pipeline/launcher.py)."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "launch",
        help="run the hub and the nodes of a launch file",
        description="Start the Zenoh hub and every node of the YAML launch file as child processes, prefix their logs, "
        "restart crashed nodes (up to max_restarts), stop on Ctrl-C or SIGTERM (exit code 130 / 143), when all nodes "
        "finished, or when no node made progress for the launch file's stall_timeout_s (exit code 1).",
    )
    p.add_argument("config", help="launch file (YAML), e.g. launch/kitti.yaml")
    p.add_argument("--endpoint", default=None, help="override the launch file's hub endpoint ('auto' = a free port)")
    p.set_defaults(func=run)


def run(args) -> int:
    from mot3d.node_settings import settings_of
    from pipeline.launcher import Launcher, handle_stop_signals, load_launch_file

    handle_stop_signals()  # SIGTERM stops the launch as Ctrl-C does (exit code 143)
    config = load_launch_file(args.config, settings_of)
    if args.endpoint:
        config.endpoint = args.endpoint
    return Launcher(config).run()
