"""`mot3d monitor [--stream S] [--once]`: a live terminal view of a running pipeline — running metrics
per class, frames/s and end-to-end latency per stream, node liveness and health counters.

The monitor only listens: its callbacks queue what arrives and never block, so it cannot slow
the pipeline down. Liveness comes from the nodes' liveliness tokens, which the hub withdraws the
moment a node's connection drops, so a node that dies is shown DEAD at the next refresh (a node
on another host: when its host's link lease expires, `lease_s` of the launch file). A monitor that
joins a running pipeline shows it at once: liveliness comes with its history, and metrics and
health from the publishers' caches of their last message (`bus.latest_subscriber`).
"""

from __future__ import annotations

import json
import queue
import sys
import time

REFRESH_S = 0.25


def add_parser(sub) -> None:
    p = sub.add_parser("monitor", help="live view of a running pipeline's metrics, streams and nodes")
    p.add_argument("--stream", default=None, help="show only this stream (default: all)")
    p.add_argument(
        "--once",
        action="store_true",
        help="print one snapshot (once metrics and every live node's health are in) and exit",
    )
    p.add_argument("--json", action="store_true", help="with --once: print the snapshot as JSON")
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        help="with --once: seconds to wait for the hub and then for a snapshot (default: 10)",
    )
    p.add_argument("--endpoint", default="", help="hub endpoint (default: tcp/127.0.0.1:7447)")
    p.add_argument(
        "--launch",
        default=None,
        metavar="FILE",
        help="with --host: join the router of that host of a launch file with 'hosts' (with its 'security': "
        "as the client 'monitor', with the monitor's certificate)",
    )
    p.add_argument("--host", default=None, help="with --launch: the host whose router to join")
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE", help="with --launch: a parameter of the file"
    )
    p.set_defaults(func=run)


class BusFeed:
    """Subscriptions that queue (kind, ...) events for the main thread."""

    def __init__(self, session, stream: str | None):
        import zenoh

        from pipeline import bus

        self.events: queue.SimpleQueue = queue.SimpleQueue()
        events = self.events
        tracks_key = bus.tracks_key(stream or "*")
        # metrics and health with history: the publishers' caches give their latest values at once
        self._subscribers = [
            bus.latest_subscriber(
                session,
                f"{bus.METRICS_PREFIX}/**",
                lambda s: events.put(("metrics", s.payload.to_bytes(), str(s.key_expr))),
            ),
            bus.latest_subscriber(
                session, f"{bus.HEALTH_PREFIX}/*", lambda s: events.put(("health", s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                tracks_key, lambda s: events.put(("tracks", s.payload.to_bytes(), time.time_ns()))
            ),
            session.liveliness().declare_subscriber(
                f"{bus.ALIVE_PREFIX}/*",
                lambda s: events.put(("alive", str(s.key_expr).rsplit("/", 1)[1], s.kind == zenoh.SampleKind.PUT)),
                history=True,
            ),
        ]

    def pump(self, state, timeout: float) -> None:
        """Apply the queued events to `state`, waiting up to `timeout` for the first."""
        from pipeline import bus, codecs
        from pipeline.mcap_io import peek_header

        deadline = time.monotonic() + timeout
        while True:
            try:
                event = self.events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return
            kind = event[0]
            try:
                if kind == "metrics":
                    state.on_metrics(codecs.decode(codecs.Metrics, event[1]), event[2][len(bus.METRICS_PREFIX) + 1 :])
                elif kind == "health":
                    state.on_health(codecs.decode(codecs.Health, event[1]))
                elif kind == "tracks":
                    header = peek_header(event[1])
                    if header is not None:
                        state.on_tracks(header, event[2])
                elif kind == "alive":
                    state.on_alive(event[1], event[2])
            except codecs.MessageError:
                pass  # a malformed message is the publisher's problem; its receivers count it
            if time.monotonic() >= deadline:
                return

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()


def connect(endpoint: str, timeout: float, extra: dict | None = None):
    """A client session, retrying while the hub is not up yet (the monitor may start first)."""
    from pipeline import bus

    deadline = time.monotonic() + timeout
    while True:
        try:
            return bus.open_client(endpoint, extra)
        except Exception as exc:  # zenoh.ZError: nobody listens on the endpoint yet
            if time.monotonic() > deadline:
                raise ConnectionError(
                    f"no hub at {endpoint} within {timeout:.0f} s ({bus.zenoh_reason(exc)})"
                ) from None
            time.sleep(0.2)


def launch_host_endpoint(launch_file: str | None, host: str | None, params: list[str] = ()) -> tuple[str, dict]:
    """(endpoint, client settings) of the monitor on `host` of a launch file with hosts."""
    from mot3d.commands.launch import parse_params
    from mot3d.node_settings import settings_of
    from pipeline.errors import InputError
    from pipeline.launcher import load_launch_file
    from pipeline.roles import MONITOR

    if not launch_file or not host:
        raise InputError("--launch FILE and --host NAME go together")
    hosts = load_launch_file(launch_file, settings_of, parse_params(list(params))).hosts
    if host not in hosts.hosts:
        raise InputError(f"no host '{host}' (hosts: {', '.join(hosts.hosts) or 'none'})", launch_file)
    return hosts.endpoint(host), hosts.client_settings(MONITOR)


def run(args) -> int:
    from rich.console import Console
    from rich.live import Live

    from mot3d.monitor_view import MonitorState, render
    from pipeline import bus

    endpoint, extra = args.endpoint or bus.DEFAULT_ENDPOINT, None
    if args.launch or args.host:
        endpoint, extra = launch_host_endpoint(args.launch, args.host, args.param)
    try:
        session = connect(endpoint, args.timeout if args.once else float("inf"), extra)
    except ConnectionError as exc:
        print(f"mot3d monitor: error: {exc}", file=sys.stderr)
        return 1
    state = MonitorState(args.stream)
    feed = BusFeed(session, args.stream)
    try:
        if args.once:
            deadline = time.monotonic() + args.timeout
            while not state.has_snapshot() and time.monotonic() < deadline:
                feed.pump(state, REFRESH_S)
            snapshot = state.snapshot()
            if args.json:
                print(json.dumps(snapshot.to_dict(), indent=2))
            else:
                Console(highlight=False, width=None if sys.stdout.isatty() else 160).print(render(snapshot))
            if not state.has_snapshot():
                print(
                    f"mot3d monitor: no complete snapshot within {args.timeout:.0f} s (no metrics, or a node without health)",
                    file=sys.stderr,
                )
                return 1
            return 0
        with Live(render(state.snapshot()), refresh_per_second=1 / REFRESH_S, screen=False) as live:
            while True:
                feed.pump(state, REFRESH_S)
                live.update(render(state.snapshot()))
    except KeyboardInterrupt:
        return 0
    finally:
        feed.close()
        session.close()
