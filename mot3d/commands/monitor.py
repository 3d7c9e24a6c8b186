"""`mot3d monitor [--stream S] [--once]`: a live terminal view of a running pipeline — running metrics
per class, frames/s and end-to-end latency per stream, node liveness and health counters.

The monitor only listens: its callbacks queue what arrives and never block, so it cannot slow
the pipeline down. Liveness comes from the nodes' liveliness tokens, which the hub withdraws the
moment a node's connection drops, so a node that dies is shown DEAD at the next refresh.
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
    p.set_defaults(func=run)


class BusFeed:
    """Subscriptions that queue (kind, ...) events for the main thread."""

    def __init__(self, session, stream: str | None):
        import zenoh

        from pipeline import bus

        self.events: queue.SimpleQueue = queue.SimpleQueue()
        events = self.events
        tracks_key = bus.tracks_key(stream or "*")
        self._subscribers = [
            session.declare_subscriber(
                f"{bus.METRICS_PREFIX}/**", lambda s: events.put(("metrics", s.payload.to_bytes(), str(s.key_expr)))
            ),
            session.declare_subscriber(
                f"{bus.HEALTH_PREFIX}/*", lambda s: events.put(("health", s.payload.to_bytes()))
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


def connect(endpoint: str, timeout: float):
    """A client session, retrying while the hub is not up yet (the monitor may start first)."""
    from pipeline import bus

    deadline = time.monotonic() + timeout
    while True:
        try:
            return bus.open_client(endpoint)
        except Exception as exc:  # zenoh.ZError: nobody listens on the endpoint yet
            if time.monotonic() > deadline:
                raise ConnectionError(f"no hub at {endpoint} within {timeout:.0f} s ({exc})") from None
            time.sleep(0.2)


def run(args) -> int:
    from rich.console import Console
    from rich.live import Live

    from mot3d.monitor_view import MonitorState, render
    from pipeline import bus

    endpoint = args.endpoint or bus.DEFAULT_ENDPOINT
    try:
        session = connect(endpoint, args.timeout if args.once else float("inf"))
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
