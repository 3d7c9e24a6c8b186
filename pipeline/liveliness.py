"""Following other nodes' presence on the bus by their liveliness tokens (`mot/@alive/<node>`).

`UntilGone` is how a node that serves the others (the recorder, the viewer) knows the run is over:
the nodes it watches were all seen, then all left the bus and stayed away for a while (a launcher
restarting one of them does not end it). A liveliness subscriber sees a node alive for a moment too,
which polling `alive_nodes()` could miss.

`LivelinessWatch` tells a producer that is slow or stopped (still alive: keep waiting) from one that
is gone (its end will not come: stop waiting after a time-out): the evaluator's view of the tracker.
"""

from __future__ import annotations

import threading
import time

from pipeline import bus


class UntilGone:
    """Whether the watched nodes were all seen alive and have all been gone for `linger` s.
    Follows their liveliness tokens with a subscriber, so a node alive for a moment is seen too."""

    def __init__(self, session, names: list[str], linger: float):
        self.names = set(names)
        self.linger = linger
        self.seen: set[str] = set()
        self.alive: set[str] = set()
        self.gone_since: float | None = None
        self._lock = threading.Lock()
        self._subscriber = None
        if self.names:
            self._subscriber = session.liveliness().declare_subscriber(
                f"{bus.ALIVE_PREFIX}/*", self._on_token, history=True
            )

    def _on_token(self, sample) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.seen.add(name)
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def __call__(self) -> bool:
        if not self.names:
            return False
        with self._lock:
            waiting = self.seen & self.names != self.names or self.alive & self.names
        now = time.monotonic()
        if waiting:
            self.gone_since = None
            return False
        if self.gone_since is None:
            self.gone_since = now
        return now - self.gone_since >= self.linger

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()


class LivelinessWatch:
    """Whether named nodes are on the bus now, and for how long they have not been."""

    def __init__(self, session, names: list[str]):
        import zenoh

        self._put = zenoh.SampleKind.PUT
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._since: dict[str, float] = {name: time.monotonic() for name in names}  # gone since (not alive)
        self._subscriber = session.liveliness().declare_subscriber(
            f"{bus.ALIVE_PREFIX}/*", self._on_token, history=True
        )

    def _on_token(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[1]
        with self._lock:
            if sample.kind == self._put:
                self._alive.add(name)
            else:
                self._alive.discard(name)
                self._since[name] = time.monotonic()

    def alive(self, name: str) -> bool:
        with self._lock:
            return name in self._alive

    def gone_for(self, name: str) -> float:
        """Seconds since `name` left the bus (or since we started watching, if it never came); 0 while alive."""
        with self._lock:
            if name in self._alive:
                return 0.0
            return time.monotonic() - self._since.get(name, time.monotonic())

    def close(self) -> None:
        self._subscriber.undeclare()
