"""viewer: a live Foxglove view of the pipeline, served as a Foxglove WebSocket (foxglove-sdk).

Open Foxglove, "Open connection" -> "Foxglove WebSocket" -> ws://127.0.0.1:<port> (default 8765),
and import launch/foxglove_layout.json. The channels (pipeline/foxglove_scene.py): per stream the
point cloud, the detections of each source, the tracks (a colour per id, "id class" text, the
velocity as an arrow, a short trail), the ground truth and the transforms (world <- ego from the
poses, ego <- velodyne from the clouds' extrinsic); the running metrics and every node's health as
JSON channels (/metrics/<evaluator>.car.sAMOTA plots; /health.nodes is a table).

It never slows the pipeline. Its subscriptions are best-effort: the callback on zenoh's network
thread only puts the payload into a bounded inbox and drops it when the inbox is full (counted as
`dropped` in the viewer's health), so the viewer's link drains at the pace of the network whatever
the conversion costs; it is never a RELIABLE + BLOCK consumer holding a publisher back. Towards
the WebSocket clients foxglove-sdk keeps a bounded backlog per client (--client-backlog messages)
and drops its oldest messages when a client reads too slowly, so a stalled client costs memory up
to that bound and nothing else.

The WebSocket listens on 127.0.0.1 unless --host says otherwise. With --wait-for it joins the bus
(and publishes its first health message) only once the named nodes are up: a recorder started at
the same time then records all of it. With --until-gone the viewer stops --linger seconds after the
named nodes all left the bus (as the recorder does); without it, on Ctrl-C or SIGTERM. Stopping, it
leaves the bus first and gives the WebSocket server --stop-timeout seconds: foxglove-sdk 0.30.3's
`WebSocketServer.stop()` waits for every client to close, and one that stopped reading never does
(measured: still blocked after 150 s), so such a client is left to the kernel when the process ends.
"""

from __future__ import annotations

import logging
import threading

from nodes.viewer.settings import ViewerConfig
from pipeline import bus, codecs
from pipeline.errors import InputError
from pipeline.foxglove_scene import FoxgloveSink, SceneConverter
from pipeline.liveliness import UntilGone

log = logging.getLogger("mot3d.viewer")

SUBSCRIPTIONS = (  # (key expression, message type) of what is shown
    ("mot/*/points", codecs.PointCloud),
    ("mot/*/detections/*", codecs.Detections),
    ("mot/*/groundtruth", codecs.GroundTruth),
    ("mot/*/tracks", codecs.Tracks),
    ("mot/*/pose/*", codecs.EgoPose),
    (f"{bus.METRICS_PREFIX}/**", codecs.Metrics),
    (f"{bus.HEALTH_PREFIX}/*", codecs.Health),
)


class Subscriptions:
    """foxglove-sdk ServerListener: counts the WebSocket clients' channel subscriptions."""

    def __init__(self):
        self.active = 0

    def on_subscribe(self, client, channel) -> None:
        self.active += 1
        log.info("client %d subscribed to %s", client.id, channel.topic)

    def on_unsubscribe(self, client, channel) -> None:
        self.active -= 1


class Viewer(bus.NodeLogic):
    """Bus messages in (best-effort), Foxglove messages out on the server's context."""

    receive_timeout = 0.25

    def __init__(self, config: ViewerConfig, node: bus.BusNode, server, context, listener: Subscriptions):
        self.config = config
        self.node = node
        self.server = server
        self.listener = listener
        self.converter = SceneConverter(config.trail_frames)
        self.sink = FoxgloveSink(context)
        self.all_gone: UntilGone | None = None
        self._errors = 0

    def subscribe(self) -> None:
        wait_for = [n for n in self.config.wait_for.split(",") if n]
        if wait_for:
            self.node.wait_for(wait_for, self.config.wait_timeout, setting="--wait-timeout")
        for key_expr, cls in SUBSCRIPTIONS:
            self.node.subscribe(key_expr, cls, reliable=False)
        self.all_gone = UntilGone(
            self.node.session, [n for n in self.config.until_gone.split(",") if n], self.config.linger
        )

    def handle(self, received: bus.Received) -> None:
        try:
            for out in self.converter.convert(received.key, received.message):
                self.sink.log(out)
        except Exception:  # one bad conversion must not take the view down
            if not self._errors:
                log.exception("could not convert a message on %s (further errors counted)", received.key)
            self._errors += 1
            self.node.count("conversion_errors")

    def tick(self) -> None:
        self.node.extra.update(
            port=self.server.port, foxglove_messages=self.sink.logged, client_subscriptions=self.listener.active
        )

    def done(self) -> bool:
        return self.all_gone()

    def finish(self) -> None:
        self.all_gone.close()
        log.info("the watched nodes left the bus: %d Foxglove messages served", self.sink.logged)


def start_server(config: ViewerConfig, context, listener):
    import foxglove

    try:
        return foxglove.start_server(
            name="mot3d",
            host=config.host,
            port=config.port,
            context=context,
            server_listener=listener,
            message_backlog_size=config.client_backlog,
        )
    except Exception as exc:  # foxglove-sdk raises its own error type when it cannot listen
        raise InputError(f"cannot serve a Foxglove WebSocket on {config.host}:{config.port}: {exc}") from None


def stop_server(server, timeout: float) -> None:
    """server.stop(), given `timeout` seconds (see the module docstring)."""
    stopping = threading.Thread(target=server.stop, name="foxglove-stop", daemon=True)
    stopping.start()
    stopping.join(timeout)
    if stopping.is_alive():
        log.warning(
            "the WebSocket server did not close its clients within %.0f s (a client stopped reading); leaving", timeout
        )


def run(config: ViewerConfig) -> int:
    import foxglove

    context, listener = foxglove.Context(), Subscriptions()
    server = start_server(config, context, listener)
    log.info(
        "Foxglove WebSocket on ws://%s:%d (Foxglove: Open connection -> Foxglove WebSocket)", config.host, server.port
    )
    try:
        node = bus.BusNode(config.name, config.endpoint, inbox_size=config.inbox, announce=False)
        return bus.run_node(node, Viewer(config, node, server, context, listener))  # leaves the bus first
    finally:
        stop_server(server, config.stop_timeout)


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("viewer", __doc__, ViewerConfig, run, argv)
