"""Log lines that cannot flood: at most one line per reason per period.

A node that receives a flood of bad messages (a misbehaving peer, a replay of a broken
recording) must still say what it rejects, but one line per message writes megabytes a second
and buries everything else. `RateLimitedLog` logs the first event of a reason, then at most one
line per reason every `period_s` seconds, each carrying how many events of that reason it did
not log since the previous line; `flush()` logs the counts still pending (a node calls it when it
stops, so the last suppressed ones are accounted for). The exact counts are the health
counters' job; these lines say what happened and roughly how often.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable


class RateLimitedLog:
    """`warning(reason, fmt, *args)`: one log line per `reason` per `period_s` seconds."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0, clock: Callable[[], float] = time.monotonic):
        self.logger = logger
        self.period_s = period_s
        self.clock = clock
        self._next: dict[str, float] = {}  # reason -> earliest time of its next line
        self._suppressed: dict[str, int] = {}  # reason -> events not logged since its last line

    def warning(self, reason: str, fmt: str, *args) -> bool:
        """Log this event unless a line of the same reason went out less than `period_s` ago
        (then only count it). Returns whether a line was written."""
        now = self.clock()
        if now < self._next.get(reason, -float("inf")):
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
            return False
        self._next[reason] = now + self.period_s
        suppressed = self._suppressed.pop(reason, 0)
        if suppressed:
            fmt += " (and %d more %s since the last such line)"
            args = (*args, suppressed, reason)
        self.logger.warning(fmt, *args)
        return True

    def flush(self) -> None:
        """One line per reason with events not yet logged."""
        for reason, count in sorted(self._suppressed.items()):
            self.logger.warning("%d more %s not logged one by one", count, reason)
        self._suppressed.clear()
