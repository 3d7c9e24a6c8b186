"""When a node's next message is due: the window in which keeping its code warm pays.

A node fed at a steady rate (a 10 Hz sensor) idles most of each period, and while it idles the
host refills the CPU's caches with other work: its next message then runs cold
(docs/latency.md). Running the message path on scratch data every few milliseconds while idle
(`bus.BusNode.keep_warm`) brings the next message's latency down to the hot figure, but doing it
for the whole period costs a tenth of a core at 10 Hz, and for ever once the stream has ended.
Only the last part of a period matters: the caches need to be warm when the message arrives, not
right after the previous one. So the warm-ups run in the last quarter (`1 - WARM_FROM`) before
the expected arrival, and before the second and third expected interval, for a frame dropped
on the way; after `WARM_UNTIL` intervals a stream that has paused or ended is not warmed for
until its next message.

But not while the message may be arriving: a warm-up holds the interpreter, and a message that
arrives during one waits in zenoh's thread until it is done (in the pipeline at 10 Hz, with the
warm-ups running up to the arrival, 28% of the frames arrived during one of 0.8 ms, and those
made most of the tail of the hop to the tracker). So the last warm-up before each expected
arrival starts the arrivals' jitter and a warm-up's duration before it (`lead`; `wait` times the
look for it), and none runs from then until the next window: a frame that is merely late is not
run into either. The jitter is the 90th percentile of the last intervals'
distance from their median (at least `JITTER_FLOOR_S`), the duration the 90th percentile of the
last warm-ups' (`job_took`).

A node's other periodic work is kept out of the frames' way too: the evaluator's running
metrics (8-27 ms of a core every second over 387 frames) delayed the frames that arrived meanwhile on their way
to the tracker (stamp -> the tracker's callback p50 3.55 ms for those against 0.77 ms), so it
computes them when such a job ends `jitter()` before the next frame is due (`clear_for`; a job
too long to end so anywhere is given less, nodes/evaluator/node.py, so it starts right after a
frame).

The evaluator learns the frames' cadence from the tracks' stamps, which are regular (the sensor's
clock) where arrival times carry the pipeline's jitter. But a stamp is the publishing host's wall
clock, and across hosts the clocks may be seconds apart: `StampClock` maps a stream's stamps to
this host's clock with the smallest (arrival - stamp) of its last `OFFSET_SAMPLES` messages, the
clocks' offset plus the fastest delivery.

The expected interval is the median of the last `INTERVALS` intervals between arrivals, as the
keep-warm thread sees them: it looks every `period_s`, so the messages of one burst (a frame's
detections and, in another key, its pose) count as one arrival, and a cadence faster than
`period_s` leaves no interval to learn from and no idle time to warm in.
"""

from __future__ import annotations

import math
from collections import deque
from statistics import median

WARM_FROM = 0.75  # of an expected interval: the warm-ups run from there to the quiet band before its end
WARM_UNTIL = 3  # expected intervals after the last arrival: they stop until the next one
INTERVALS = 16  # the expected interval is the median of the last so many (and the jitter, the duration)
JITTER_FLOOR_S = 0.001  # the jitter allowed for before an expected arrival is at least this
LOOK_EARLY_S = 0.0005  # the look for the last warm-up is this much early: a sleep returns late
OFFSET_SAMPLES = 64  # StampClock: the offset is the least (arrival - stamp) of the last so many


def upper(values) -> float:
    """The 90th percentile of `values` (the nearest rank below it), 0 for none."""
    ordered = sorted(values)
    return ordered[int(0.9 * (len(ordered) - 1))] if ordered else 0.0


class ArrivalCadence:
    """Fed the time of the latest arrival every time it looks (`observe`) and the duration of each
    of the node's jobs (`job_took`: a warm-up, the evaluator's metrics), says whether now is in the window before the next one is due (`due`), how
    long to sleep before looking again (`wait`), and whether a job fits before it (`clear_for`)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s  # how often it looks; shorter intervals are one burst
        self.intervals: deque[float] = deque(maxlen=INTERVALS)
        self.durations: deque[float] = deque(maxlen=INTERVALS)  # of the node's last jobs
        self.last = 0.0  # the latest arrival seen (monotonic s; 0: none yet)

    def observe(self, last_arrival: float) -> None:
        """The time of the latest arrival, as the node knows it now."""
        if last_arrival == self.last:
            return
        if self.last and last_arrival - self.last >= self.period_s:
            self.intervals.append(last_arrival - self.last)
        self.last = last_arrival

    def job_took(self, duration_s: float) -> None:
        """One of the node's jobs (a warm-up, a metrics message) took `duration_s`."""
        self.durations.append(duration_s)

    def job_s(self) -> float:
        """How long a job takes: the 90th percentile of the last ones (0: none yet)."""
        return upper(self.durations)

    def expected_interval(self) -> float | None:
        """Median of the intervals learnt (None: none yet)."""
        return median(self.intervals) if self.intervals else None

    def jitter(self) -> float:
        """How far an arrival may come before the expected time: the 90th percentile of the last
        intervals' distance from their median, at least JITTER_FLOOR_S."""
        interval = self.expected_interval() or 0.0
        return max(JITTER_FLOOR_S, upper(abs(i - interval) for i in self.intervals))

    def lead(self) -> float | None:
        """How long before each expected arrival the last warm-up starts: the arrivals' jitter
        and a warm-up's duration (None: no interval learnt yet)."""
        if not self.intervals:
            return None
        return self.jitter() + self.job_s()

    def _to_next_arrival(self, idle: float) -> tuple[int, float]:
        """(k, time left to k expected intervals after the last arrival), the first such not yet passed."""
        interval = self.expected_interval()
        k = max(1, math.ceil(idle / interval))
        return k, k * interval - idle

    def due(self, now: float) -> bool:
        """Whether `now` (at least `period_s` after the last arrival) lies in the last quarter
        before one of the next WARM_UNTIL expected arrivals, and at least `lead()` before it."""
        lead = self.lead()
        if lead is None:
            return False
        idle = now - self.last
        k, left = self._to_next_arrival(idle)
        in_window = lead <= left <= (1 - WARM_FROM) * self.expected_interval()
        return idle >= self.period_s and k <= WARM_UNTIL and in_window

    def wait(self, now: float) -> float:
        """How long to sleep before looking again: `period_s`, or less when the look after that
        would miss the last start before an expected arrival (LOOK_EARLY_S before it)."""
        lead = self.lead()
        if lead is None:
            return self.period_s
        _, left = self._to_next_arrival(now - self.last)
        to_last_start = left - lead - LOOK_EARLY_S
        return to_last_start if 0 < to_last_start < self.period_s else self.period_s

    def clear_for(self, now: float, duration_s: float) -> bool:
        """Whether a job of `duration_s` started `now` ends `jitter()` before the next expected
        arrival; also when there is no cadence to keep clear of (no interval learnt: not yet, or
        messages closer than `period_s`, as flat out) or the arrivals stopped (WARM_UNTIL
        intervals overdue)."""
        if not self.intervals:
            return True
        k, left = self._to_next_arrival(now - self.last)
        return k > WARM_UNTIL or (k == 1 and left - duration_s >= self.jitter())


class StampClock:
    """One stream's stamps (its publisher's wall clock) on this host's wall clock. `local(stamp,
    arrival)`, fed every message of the stream with the local wall time it arrived at, is the
    stamp plus the least (arrival - stamp) of the last OFFSET_SAMPLES messages: the two clocks'
    offset plus the fastest delivery among them. On one host that is the stamp a delivery later
    (about 1 ms here); with the stamping host's clock seconds ahead or behind, it is still the
    time the message would have come at, so a cadence learnt from it says when the next frame
    is due on this host's clock. A stream whose stamps change clock (a switch to another
    detector) needs a fresh one: a clock behind makes the deliveries look longer, and the least
    of the window would be the old clock's until it leaves the window."""

    def __init__(self) -> None:
        self.deliveries: deque[float] = deque(maxlen=OFFSET_SAMPLES)  # arrival - stamp, s

    def local(self, stamp_s: float, arrival_s: float) -> float:
        self.deliveries.append(arrival_s - stamp_s)
        return stamp_s + min(self.deliveries)
