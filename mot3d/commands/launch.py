"""`mot3d launch CONFIG.yaml [--host NAME] [--out OUT]`: run the hub and the nodes of a launch file
(see pipeline/launcher.py; several hosts: pipeline/hosts.py)."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "launch",
        help="run the hub and the nodes of a launch file",
        description="Start the Zenoh hub and every node of the YAML launch file as child processes, prefix their logs, "
        "restart crashed nodes (up to max_restarts), stop on Ctrl-C or when all nodes finished. A launch file with "
        "'hosts' runs one host per command: --host NAME starts that host's router (listening on its address, "
        "connected to the other hosts' routers; with 'security', mutual TLS and the generated access control) and "
        "that host's nodes.",
    )
    p.add_argument("config", help="launch file (YAML), e.g. launch/kitti_train.yaml")
    p.add_argument("--endpoint", default=None, help="override the launch file's hub endpoint ('auto' = a free port)")
    p.add_argument("--host", default=None, help="with 'hosts' in the launch file: the host to run")
    p.add_argument(
        "--out",
        default=None,
        help="also collect, on this hub, the run's tracks, final metrics and health into OUT/ (data_0/SSSS.txt, "
        "metrics.json, health.json, run.json with the launcher's events and the hosts lost), as `mot3d run` writes",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from mot3d.dataset_run import Collector, latency_stats
    from mot3d.node_settings import settings_of
    from pipeline.launcher import Launcher, load_launch_file

    config = load_launch_file(args.config, settings_of)
    if args.endpoint:
        config.endpoint = args.endpoint
    launcher = Launcher(config, host=args.host)
    if args.out is None:
        return launcher.run()
    launcher.hub = launcher.open_hub()
    collector = Collector(launcher.hub)
    try:
        code = launcher.run()
    finally:
        collector.stop()
        launcher.hub.close()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = collector.write(out, collector.streams(), [])
    summary["tracks_latency_ms"] = collector.tracks_latency_ms()
    summary["tracks_latency_ms_by_stream"] = {s: latency_stats(v) for s, v in collector.tracks_latencies().items()}
    lost = launcher.host_watch.lost if launcher.host_watch is not None else []
    summary["launcher"] = {"exit_code": code, "events": launcher.events, "hosts_lost": lost}
    (out / "run.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"mot3d launch: {summary['tracks_messages']} tracks messages -> {out / 'data_0'}; final metrics: "
        f"{'yes' if summary['final_metrics'] else 'NO'}; hosts lost: {', '.join(lost) or 'none'}"
    )
    return code
