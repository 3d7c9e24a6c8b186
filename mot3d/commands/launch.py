"""`mot3d launch CONFIG.yaml [--host NAME]`: run the hub and the nodes of a launch file (see
pipeline/launcher.py; several hosts: pipeline/hosts.py), and, when the file (or --out) names an
output folder, write the run's outputs as `mot3d run` does."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "launch",
        help="run the hub and the nodes of a launch file",
        description="Start the Zenoh hub and every node of the YAML launch file as child processes, prefix their logs, "
        "restart crashed nodes (up to max_restarts), stop on Ctrl-C or SIGTERM (exit code 130 / 143), when all nodes "
        "finished, or when no node made progress for the launch file's stall_timeout_s (exit code 1). With an output "
        "folder (the file's `out`, or --out), write OUT/data_0/SSSS.txt (the tracks of every stream), "
        "OUT/metrics.json (the final metrics), OUT/health.json and OUT/run.json, as `mot3d run` does. A launch file "
        "with 'hosts' runs one host per command: --host NAME starts that host's router (listening on its address, "
        "connected to the other hosts' routers; with 'security', mutual TLS and the generated access control) and "
        "that host's nodes; its outputs are what reaches that host.",
    )
    p.add_argument("config", help="launch file (YAML), e.g. launch/kitti_train.yaml")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="value of a parameter of the launch file (its `params`), e.g. --param data=../shared/kitti",
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default: the launch file's `out`, else none; with --host only this option: the host "
        "given it collects what reaches it)",
    )
    p.add_argument("--endpoint", default=None, help="override the launch file's hub endpoint ('auto' = a free port)")
    p.add_argument("--host", default=None, help="with 'hosts' in the launch file: the host to run")
    p.set_defaults(func=run)


def parse_params(items: list[str]) -> dict[str, str]:
    """--param NAME=VALUE options as a mapping."""
    from pipeline.errors import InputError

    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise InputError(f"--param takes NAME=VALUE, found {item!r}")
        params[name] = value
    return params


def run(args) -> int:
    from pathlib import Path

    from mot3d.dataset_run import run_launch, summary_line, write_outputs
    from mot3d.node_settings import settings_of
    from pipeline.launcher import Launcher, handle_stop_signals, load_launch_file

    handle_stop_signals()  # SIGTERM stops the launch as Ctrl-C does (exit code 143)
    config = load_launch_file(args.config, settings_of, parse_params(args.param))
    if args.endpoint:
        config.endpoint = args.endpoint
    out = args.out or (config.out if args.host is None else None)  # one host collects: the one given --out
    if out is None:
        return Launcher(config, host=args.host).run()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = run_launch(config, host=args.host)
    summary = write_outputs(result, out)
    streams = len(list((out / "data_0").glob("*.txt"))) if (out / "data_0").is_dir() else 0
    print(summary_line("mot3d launch", summary, streams, out))
    return result.exit_code
