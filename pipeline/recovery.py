"""What a restarted node needs to catch up: its publishers' recent messages, kept and answered on
request, and the merge of those with what arrives live meanwhile.

Publisher side. A `MessageCache` keeps the last CACHE_SAMPLES payloads a publisher sent on its
key (message types a consumer cannot do without: detections, poses, ground truth, tracks, starts
and ends of streams, source switches). A node's `CacheQueryable` answers queries on
`mot/@cache/<node>/<key expression>` with every cached payload of its publishers whose key
intersects the expression, in the order they were sent, each reply on `mot/@cache/<node>/<key>`
with the publisher session as attachment.

Consumer side (`CatchUp`). A node the launcher restarted subscribes as usual, but what arrives
live is held back while it queries `mot/@cache/*/<key expression>`; then it delivers the cached
messages, then the held-back live ones that the caches did not already hold (the same publisher
session and key, a sequence number not above the cached ones), then goes live. The subscription
is declared before the query, so every message is in the cache answer or arrives live (or both):
nothing falls between them, and nothing is delivered twice. A message older than the caches is
lost; the consumer sees the gap in the sequence numbers and says so.
"""

from __future__ import annotations

import threading
from collections import deque

CACHE_PREFIX = "mot/@cache"
CACHE_SAMPLES = 4096  # payloads kept per publisher (a KITTI sequence has at most 1,100 frames)
CATCH_UP_TIMEOUT_S = 60.0  # for the cache answers of one subscription


class MessageCache:
    """The last `size` payloads of one publisher (thread-safe: a zenoh thread reads it)."""

    def __init__(self, key: str, session_id: str, size: int = CACHE_SAMPLES):
        self.key = key
        self.session_id = session_id
        self._payloads: deque[bytes] = deque(maxlen=size)
        self._lock = threading.Lock()

    def send_and_add(self, send, payload: bytes | bytearray):
        """`send(payload)`, then `payload` kept, with no query answered in between (returns what
        `send` returned): a query answered after the send has the payload, so a consumer that
        subscribed too late to get it live gets it from the cache. Kept after the send, off the message's way: at a frame's time
        after 100 ms idle the entry took 22 us of the replay's 167 (docs/latency.md)."""
        with self._lock:
            sent = send(payload)
            self._payloads.append(bytes(payload))
            return sent

    def payloads(self) -> list[bytes]:
        with self._lock:
            return list(self._payloads)


class CacheQueryable:
    """Answers `mot/@cache/<node>/<key expression>` from a node's caches."""

    def __init__(self, session, node: str):
        import zenoh

        self._zenoh = zenoh
        self.prefix = f"{CACHE_PREFIX}/{node}"
        self.caches: list[MessageCache] = []
        self._queryable = session.declare_queryable(f"{self.prefix}/**", self._on_query)

    def _on_query(self, query) -> None:
        wanted = str(query.key_expr).split("/", 3)[3]  # mot/@cache/<node or *>/<key expression>
        wanted_expr = self._zenoh.KeyExpr(wanted)
        block = self._zenoh.CongestionControl.BLOCK
        for cache in list(self.caches):
            if wanted_expr.intersects(self._zenoh.KeyExpr(cache.key)):
                for payload in cache.payloads():
                    query.reply(
                        f"{self.prefix}/{cache.key}",
                        payload,
                        congestion_control=block,
                        attachment=cache.session_id.encode(),
                    )

    def close(self) -> None:
        self._queryable.undeclare()


class CatchUp:
    """Holds a subscription's live items back until the caches answered (see the module docstring).
    `hold(item)` is called by the subscription's callback. The items are the bus's: `make_item(key,
    payload, session)` builds one of a cached payload, `describe(item)` gives (key, session,
    payload) back, `seq_of(payload)` the payload's sequence number (None if unreadable), and
    `deliver(item)` passes one on, in order."""

    def __init__(self, deliver, seq_of, make_item, describe):
        self._deliver = deliver
        self._seq_of = seq_of
        self._make_item = make_item
        self._describe = describe
        self._lock = threading.Lock()
        self._held: list[tuple] = []
        self._live = False  # set once the held-back items are delivered

    def hold(self, item: tuple) -> bool:
        """True if the item was held back (still catching up); False: deliver it now."""
        if self._live:
            return False
        with self._lock:
            if self._live:
                return False
            self._held.append(item)
            return True

    def run(self, session, key_expr: str) -> tuple[int, int]:
        """Query the caches, deliver their messages, then the held-back live ones; returns
        (cached messages delivered, live ones delivered after them)."""
        cached: list[tuple] = []
        newest: dict[tuple, int] = {}  # (key, session) -> highest cached sequence number
        import zenoh

        replies = session.get(
            f"{CACHE_PREFIX}/*/{key_expr}",
            timeout=CATCH_UP_TIMEOUT_S,
            consolidation=zenoh.ConsolidationMode.NONE,  # every reply, not the latest per key
            target=zenoh.QueryTarget.ALL,
        )
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue
            key = str(sample.key_expr).split("/", 3)[3]
            origin = sample.attachment.to_bytes().decode() if sample.attachment is not None else None
            payload = sample.payload.to_bytes()
            item = self._make_item(key, payload, origin)
            seq = self._seq_of(payload)
            if seq is not None:
                newest[(key, origin)] = max(seq, newest.get((key, origin), -1))
            cached.append(item)
        for item in cached:
            self._deliver(item)
        with self._lock:
            live = 0
            for item in self._held:
                key, origin, payload = self._describe(item)
                seq = self._seq_of(payload) if isinstance(payload, bytes) else None
                if seq is not None and seq <= newest.get((key, origin), -1):
                    continue  # the cache had it
                self._deliver(item)
                live += 1
            self._held = []
            self._live = True
        return len(cached), live
