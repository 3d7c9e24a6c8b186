"""Missing input made visible: a node that receives nothing its upstream says it published.

Zenoh drops a put the access control denies without telling anyone, and a subscription whose key
does not match (a typo, a renamed source) looks the same: the node just waits. `InputWatch`
follows the upstream nodes' health messages (`mot/@health/<upstream>`: what each published, per
schema) and compares them with what this node received of that schema: once an upstream has
published some for `timeout` seconds while none arrived here, the node logs one warning and its
health says so (`extra.input_missing_s`, seconds since the upstream started publishing it; the
monitor shows the node as "NO INPUT"). It clears, with a log line, when input arrives.

A sharded node (`--streams`) may rightly receive nothing while its upstream publishes other
streams: the warning names the count so that is told apart.
"""

from __future__ import annotations

import logging
import threading
import time

from pipeline import bus, codecs

log = logging.getLogger("mot3d.watch")


class InputWatch:
    def __init__(self, node: bus.BusNode, schema: str, upstream: list[str], timeout: float):
        self.node = node
        self.schema = schema
        self.upstream = list(upstream)
        self.timeout = timeout
        self.published: dict[str, int] = {}  # upstream -> its published count of the schema
        self.publishing_since: float | None = None
        self.warned = False
        self._lock = threading.Lock()
        self._subscribers = [
            node.session.declare_subscriber(f"{bus.HEALTH_PREFIX}/{name}", self._on_health) for name in self.upstream
        ]

    def _on_health(self, sample) -> None:
        try:
            health = codecs.decode(codecs.Health, sample.payload.to_bytes())
        except codecs.MessageError:
            return
        with self._lock:
            count = health.published.get(self.schema, 0)
            self.published[health.node] = count
            if count and self.publishing_since is None:
                self.publishing_since = time.monotonic()

    def check(self) -> None:
        """Call from the node's loop (`tick`): warns once input is overdue, clears when it came."""
        received = self.node.received.get(self.schema, 0)
        with self._lock:
            since, published = self.publishing_since, sum(self.published.values())
        if received:
            if self.warned:
                log.info("%s arrived at last (%d received)", self.schema, received)
                self.warned = False
            self.node.extra.pop("input_missing_s", None)
            return
        if since is None or time.monotonic() - since < self.timeout:
            return
        self.node.extra["input_missing_s"] = round(time.monotonic() - since, 1)
        if not self.warned:
            self.warned = True
            log.warning(
                "no %s received although %s published %d for %.0f s: they do not reach this node "
                "(denied by the access control, or a key that does not match ours)",
                self.schema,
                ", ".join(self.upstream),
                published,
                time.monotonic() - since,
            )

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
