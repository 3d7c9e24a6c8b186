"""When a node's next message is due: the window in which keeping its code warm pays.

A node fed at a steady rate (a 10 Hz sensor) idles most of each period, and while it idles the
host refills the CPU's caches with other work: its next message then runs cold (README,
"Latency"). Running the message path on scratch data every few milliseconds while idle
(`bus.BusNode.keep_warm`) brings the next message's latency down to the hot figure, but doing it
for the whole period costs a tenth of a core at 10 Hz, and for ever once the stream has ended.
Only the last part of a period matters: the caches need to be warm when the message arrives, not
right after the previous one. So the warm-ups run from `WARM_FROM` of the expected interval after
the last arrival until `WARM_UNTIL` intervals (a frame or two late or dropped is still warmed
for; a stream that has paused or ended is not, until its next message).

The expected interval is the median of the last `INTERVALS` intervals between arrivals, as the
keep-warm thread sees them: it looks every `period_s`, so the messages of one burst (a frame's
detections and, in another key, its pose) count as one arrival, and a cadence faster than
`period_s` leaves no interval to learn from and no idle time to warm in.
"""

from __future__ import annotations

from collections import deque
from statistics import median

WARM_FROM = 0.75  # of the expected interval after the last arrival: the warm-ups start
WARM_UNTIL = 3.0  # expected intervals after it: they stop until the next arrival
INTERVALS = 16  # the expected interval is the median of the last so many


class ArrivalCadence:
    """Fed the time of the latest arrival every time it looks (`observe`), says whether now is
    in the window before the next one is due (`due`)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s  # how often it looks; shorter intervals are one burst
        self.intervals: deque[float] = deque(maxlen=INTERVALS)
        self.last = 0.0  # the latest arrival seen (monotonic s; 0: none yet)

    def observe(self, last_arrival: float) -> None:
        """The time of the latest arrival, as the node knows it now."""
        if last_arrival == self.last:
            return
        if self.last and last_arrival - self.last >= self.period_s:
            self.intervals.append(last_arrival - self.last)
        self.last = last_arrival

    def expected_interval(self) -> float | None:
        """Median of the intervals learnt (None: none yet)."""
        return median(self.intervals) if self.intervals else None

    def due(self, now: float) -> bool:
        """Whether `now` lies in the window before the next arrival: from WARM_FROM to
        WARM_UNTIL expected intervals after the last one, and at least `period_s` after it."""
        interval = self.expected_interval()
        if interval is None:
            return False
        idle = now - self.last
        return idle >= self.period_s and WARM_FROM * interval <= idle <= WARM_UNTIL * interval
