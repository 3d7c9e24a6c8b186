"""The hub's store of node state snapshots, so that a restarted node resumes where it was.

A node whose state cannot be rebuilt from its inputs alone within the publishers' caches (the
tracker: its tracks, their ids and filters) publishes snapshots as it goes on
`mot/@state/<node>/<stream>`. The store, which the launcher runs on its hub session (it outlives
every node), keeps the last payload of each key and answers queries on `mot/@state/**` with
them; a restarted node queries `mot/@state/<its name>/*` before it subscribes to anything. The
payloads are opaque to the store: their format belongs to the node that writes them.
"""

from __future__ import annotations

import threading

STATE_PREFIX = "mot/@state"


def state_key(node: str, stream: str) -> str:
    return f"{STATE_PREFIX}/{node}/{stream}"


class StateStore:
    """Last value per key of mot/@state/**, answered to queries (on the hub session)."""

    def __init__(self, session):
        import zenoh

        self._zenoh = zenoh
        self._lock = threading.Lock()
        self._latest: dict[str, bytes] = {}
        self._subscriber = session.declare_subscriber(
            f"{STATE_PREFIX}/**", zenoh.handlers.Callback(self._on_sample, indirect=False)
        )
        self._queryable = session.declare_queryable(f"{STATE_PREFIX}/**", self._on_query)

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == self._zenoh.SampleKind.DELETE:
                self._latest.pop(key, None)
            else:
                self._latest[key] = sample.payload.to_bytes()

    def _on_query(self, query) -> None:
        wanted = self._zenoh.KeyExpr(str(query.key_expr))
        with self._lock:
            matching = [(k, v) for k, v in self._latest.items() if wanted.intersects(self._zenoh.KeyExpr(k))]
        for key, payload in matching:
            query.reply(key, payload)

    def keys(self) -> list[str]:
        with self._lock:
            return sorted(self._latest)

    def close(self) -> None:
        self._queryable.undeclare()
        self._subscriber.undeclare()


def fetch_states(session, node: str, timeout: float = 5.0) -> dict[str, bytes]:
    """The snapshots the store holds for `node`, by stream (empty without a store)."""
    out = {}
    for reply in session.get(f"{STATE_PREFIX}/{node}/*", timeout=timeout):
        if reply.ok is not None:
            out[str(reply.ok.key_expr).rsplit("/", 1)[1]] = reply.ok.payload.to_bytes()
    return out
