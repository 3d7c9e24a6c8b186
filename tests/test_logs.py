"""Rate-limited log lines: a flood of rejected messages writes one line per reason per second."""

from __future__ import annotations

import logging
import re
import time

import numpy as np
import pytest

from pipeline import bus, codecs
from pipeline.logs import RateLimitedLog


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_one_line_per_reason_per_period_with_the_suppressed_count(caplog):
    clock = FakeClock()
    limited = RateLimitedLog(logging.getLogger("test.logs"), period_s=1.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="test.logs"):
        written = [limited.warning("not_msgpack", "rejected %d", i) for i in range(5)]
        written.append(limited.warning("bad_shape", "rejected shape %d", 0))
        clock.now += 0.999
        written.append(limited.warning("not_msgpack", "rejected %d", 5))
        clock.now += 0.001
        written.append(limited.warning("not_msgpack", "rejected %d", 6))
        written += [limited.warning("bad_shape", "rejected shape %d", i) for i in (1, 2)]
        limited.flush()
        limited.flush()  # nothing left to say
    assert written == [True, False, False, False, False, True, False, True, True, False]
    assert [r.getMessage() for r in caplog.records] == [
        "rejected 0",
        "rejected shape 0",
        "rejected 6 (and 5 more not_msgpack since the last such line)",
        "rejected shape 1",
        "1 more bad_shape not logged one by one",
    ]


@pytest.mark.pipeline
def test_a_flood_of_bad_payloads_is_counted_exactly_and_logged_a_few_times(caplog):
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    consumer = bus.BusNode("consumer", endpoint)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", endpoint)
    producer.wait_for(["consumer"], timeout=10)
    key = bus.detections_key("0000", "pointrcnn")
    good = codecs.Detections(
        producer.header(codecs.Detections, "0000", 0, source="pointrcnn"), np.zeros((0, 7)), np.zeros(0), []
    )
    with caplog.at_level(logging.WARNING, logger="mot3d.bus"):
        start = time.monotonic()
        for _ in range(2000):
            producer.session.put(key, b"\x00\xff garbage")
        producer.publish(key, good)
        deadline = time.monotonic() + 20
        received = None
        while received is None and time.monotonic() < deadline:
            received = consumer.receive(timeout=0.5)
        seconds = time.monotonic() - start
        producer.close()
        consumer.close()
    hub.close()
    assert received is not None and received.message.header.frame == 0
    assert consumer.rejected == {"not_msgpack": 2000}
    lines = [r.getMessage() for r in caplog.records if "not_msgpack" in r.getMessage()]
    assert 2 <= len(lines) <= 2 + seconds  # the first, at most one a second, and the count of the rest at close
    assert lines[0].startswith(f"rejected a message on {key}: not_msgpack:")
    # every rejection is accounted for: a line of its own, in a later line's count, or in the final count
    flushed = [line for line in lines if line.endswith("not logged one by one")]
    logged = [line for line in lines if line not in flushed]
    in_counts = [int(m.group(1)) for m in (re.search(r"\(and (\d+) more not_msgpack", line) for line in logged) if m]
    assert len(logged) + sum(in_counts) + sum(int(line.split()[0]) for line in flushed) == 2000
