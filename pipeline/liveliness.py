"""Whether a node is on the bus right now, and for how long it has not been: its liveliness token
`mot/@alive/<node>` followed with a liveliness subscriber (history: a token declared before we
looked is seen too). A consumer uses it to tell a producer that is slow or stopped (still alive:
keep waiting) from one that is gone (its end will not come: stop waiting after a timeout)."""

from __future__ import annotations

import threading
import time

from pipeline import bus


class LivelinessWatch:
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
