"""pipeline.bus over a real Zenoh hub on 127.0.0.1: typed publishing, sequence gaps and resets,
rejected payloads, order across subscriptions under back-pressure, liveliness, flush."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline import bus, codecs

pytestmark = pytest.mark.pipeline

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def hub():
    endpoint = bus.free_endpoint()
    session = bus.open_hub(endpoint)
    yield endpoint
    session.close()


def detections(node: bus.BusNode, stream: str, frame: int, n: int = 2) -> codecs.Detections:
    boxes = np.full((n, 7), float(frame))
    boxes[:, 3:6] = 1.0  # sizes: the edge checks reject boxes of size 0
    return codecs.Detections(
        node.header(codecs.Detections, stream, frame, source="pointrcnn"),  # the key's source chunk
        boxes=boxes,
        scores=np.ones(n),
        classes=["Car"] * n,
    )


def receive_all(node: bus.BusNode, count: int, timeout: float = 10.0) -> list[bus.Received]:
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < count and time.monotonic() < deadline:
        received = node.receive(timeout=0.2)
        if received is not None:
            out.append(received)
    return out


def test_typed_messages_arrive_in_order_with_sequence_numbers(hub):
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    for f in range(50):
        producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", f))
    got = receive_all(consumer, 50)
    assert [r.message.header.frame for r in got] == list(range(50))
    assert [r.message.header.seq for r in got] == list(range(50))
    assert {r.key for r in got} == {"mot/0000/detections/pointrcnn"}
    np.testing.assert_array_equal(got[7].message.boxes[:, :3], np.full((2, 3), 7.0))
    assert consumer.gaps == {} and consumer.received == {"mot3d.detections": 50}
    producer.close()
    consumer.close()


def test_prepared_messages_go_out_with_their_stamp_and_the_publishers_sequence_numbers(hub):
    """A message encoded ahead (codecs.prepare) and published at its time: the consumer decodes
    it with that stamp, and prepared and plain messages on one key share one sequence (no gap)."""
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    key = bus.detections_key("0000", "pointrcnn")
    prepared = [codecs.prepare(detections(producer, "0000", f)) for f in range(20)]
    stamps = []
    for f in range(20):
        if f % 5 == 4:
            producer.publish(key, detections(producer, "0000", f))
            continue
        stamps.append(time.time_ns())
        producer.publish_prepared(key, prepared[f], stamps[-1])
    got = receive_all(consumer, 20)
    assert [r.message.header.frame for r in got] == list(range(20))
    assert [r.message.header.seq for r in got] == list(range(20))
    assert [r.message.header.stamp_ns for r in got if r.message.header.frame % 5 != 4] == stamps
    np.testing.assert_array_equal(got[7].message.boxes[:, :3], np.full((2, 3), 7.0))
    assert consumer.gaps == {} and consumer.rejected == {} and producer.published == {"mot3d.detections": 20}
    producer.close()
    consumer.close()


def test_a_publisher_declared_ahead_carries_its_keys_messages_from_the_first(hub):
    """declare_publisher (the replay and the tracker declare a stream's keys when it is announced,
    off its first frame's path): the key's messages then go out on that publisher, numbered from
    0, and nothing counts as published before them."""
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    key = bus.detections_key("0000", "pointrcnn")
    producer.declare_publisher(key, codecs.Detections)
    declared = producer._publishers[key]
    assert producer.published == {}
    for f in range(3):
        producer.publish(key, detections(producer, "0000", f))
    got = receive_all(consumer, 3)
    assert producer._publishers[key] is declared
    assert [r.message.header.seq for r in got] == [0, 1, 2]
    assert consumer.gaps == {} and producer.published == {"mot3d.detections": 3}
    producer.close()
    consumer.close()


def test_traced_nodes_report_every_hop_of_every_message_in_their_final_health(hub):
    consumer = bus.BusNode("consumer", hub, trace=True)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub, trace=True)
    producer.wait_for(["consumer"], timeout=10)
    for f in range(20):
        producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", f))
    got = []
    for f in range(20):
        got += receive_all(consumer, 1)
        if f < 19:  # the consumer's answer to each but the last, the end of its work on it
            consumer.publish(bus.tracks_key("0000"), tracks_of(consumer, got[-1].message))
            time.sleep(0.003)  # work after the answer (as the tracker's snapshots): not on the path
    consumer.receive(timeout=0.0)  # back in the loop: the last message's work is done
    assert len(got) == 20
    running, final = consumer.health_message().extra, consumer.health_message("stopping").extra
    assert not any(k.startswith("trace.") for k in running)  # the summary is computed once, at the end
    assert final.pop("trace.cpu_s") > 0  # CPU time since the first message
    hops = {k.removeprefix("trace.").rsplit(".", 1)[0] for k in final if k.startswith("trace.")}
    received = {f"detections.{h}" for h in ("stamp_to_callback", "callback_to_loop", "decode", "work")}
    published = {f"tracks.{h}" for h in ("encode", "put", "stamp_to_put")}
    assert hops == received | published | {"detections.after_output"}
    assert all(final[f"trace.{h}.n"] == 20 for h in received)
    assert all(final[f"trace.{h}.n"] == 19 for h in published | {"detections.after_output"})
    # the work on a message ends where its answer (stamped with its stamp) is put; the sleep after is not in it
    assert final["trace.detections.after_output.p50_ms"] >= 3.0 > final["trace.detections.work.p50_ms"]
    assert all(
        0 <= final[f"trace.{h}.p50_ms"] <= final[f"trace.{h}.p99_ms"] <= final[f"trace.{h}.max_ms"] for h in hops
    )
    # the producer's stamp -> put of detections spans its encode and put
    p = producer.health_message("stopping").extra
    assert p["trace.detections.stamp_to_put.max_ms"] >= p["trace.detections.put.max_ms"]
    untraced = bus.BusNode("untraced", hub, announce=False)
    assert untraced.health_message("stopping").extra == {}
    for node in (untraced, producer, consumer):
        node.close()


def tracks_of(node: bus.BusNode, dets: codecs.Detections) -> codecs.Tracks:
    n = len(dets.classes)
    h = dets.header
    return codecs.Tracks(
        node.header(codecs.Tracks, h.stream, h.frame, h.stamp_ns),
        ids=np.arange(n),
        boxes=dets.boxes,
        velocities=np.zeros((n, 3)),
        scores=dets.scores,
        classes=dets.classes,
        hits=np.ones(n, np.int64),
        time_since_update=np.zeros(n, np.int64),
    )


def test_messages_handled_on_arrival_run_on_zenohs_thread_in_order(hub):
    consumer = bus.BusNode("consumer", hub)
    handled, threads = [], set()

    def handler(received: bus.Received) -> None:
        threads.add(threading.current_thread().ident)
        handled.append(received.message.header.frame)
        if len(handled) == 30:
            consumer.wake()

    consumer.handle_on_arrival(handler)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    for f in range(30):
        producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", f))
    deadline = time.monotonic() + 10
    while len(handled) < 30 and time.monotonic() < deadline:
        assert consumer.receive(timeout=0.5) is None  # nothing is queued for the loop
    assert handled == list(range(30))
    assert threading.get_ident() not in threads
    assert consumer.received == {"mot3d.detections": 30} and consumer.gaps == {}
    consumer.handle_on_arrival(None)  # back to the inbox
    producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", 30))
    assert [r.message.header.frame for r in receive_all(consumer, 1)] == [30]
    producer.close()
    consumer.close()


def test_an_error_raised_while_handling_on_arrival_is_raised_by_receive(hub):
    consumer = bus.BusNode("consumer", hub)
    handled = []

    def handler(received: bus.Received) -> None:
        handled.append(received.message.header.frame)
        raise KeyError("broken handler")

    consumer.handle_on_arrival(handler)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    for f in range(3):
        producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", f))
    with pytest.raises(KeyError, match="broken handler"):
        for _ in range(20):
            consumer.receive(timeout=0.5)
    assert handled == [0]  # the handler got nothing after it failed: the rest wait in the inbox
    assert [r.message.header.frame for r in receive_all(consumer, 2)] == [1, 2]
    producer.close()
    consumer.close()


def test_gaps_and_publisher_restarts_are_counted(hub, caplog):
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    key = bus.detections_key("0000", "pointrcnn")
    with caplog.at_level(logging.WARNING, logger="mot3d.bus"):
        for f in range(3):
            producer.publish(key, detections(producer, "0000", f))
        producer._publishers[key].seq = 10  # as if seq 3..9 were lost
        producer.publish(key, detections(producer, "0000", 10))
        producer._publishers[key].seq = 0  # as if the producer restarted
        producer.publish(key, detections(producer, "0000", 11))
        assert len(receive_all(consumer, 5)) == 5
    assert consumer.gaps == {key: 7}
    assert consumer.publisher_resets == {key: 1}
    assert any("gap on mot/0000/detections/pointrcnn: 7 message(s) missing" in r.getMessage() for r in caplog.records)
    producer.close()
    consumer.close()


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\x00\xff garbage", "not_msgpack"),
        (
            codecs.encode(
                codecs.EndOfStream(codecs.Header("mot3d.end_of_stream", 1, "0000", -1, 0, 0, "x", "none"), 3, ["0000"])
            ),
            "wrong_schema",
        ),
    ],
)
def test_rejected_payloads_are_counted_and_the_node_keeps_going(hub, payload, reason, caplog):
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    key = bus.detections_key("0000", "pointrcnn")
    with caplog.at_level(logging.WARNING, logger="mot3d.bus"):
        producer.session.put(key, payload)
        producer.publish(key, detections(producer, "0000", 0))
        (good,) = receive_all(consumer, 1)
    assert good.message.header.frame == 0
    assert consumer.rejected == {reason: 1}
    lines = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
    assert len(lines) == 1 and f"rejected a message on {key}: {reason}:" in lines[0]
    producer.close()
    consumer.close()


def test_order_across_subscriptions_is_kept_under_back_pressure(hub):
    """Two key expressions, a tiny inbox and a slow consumer: the end marker published last must
    arrive last, after every detection (zenoh-python's default threaded callbacks reorder)."""
    consumer = bus.BusNode("consumer", hub, inbox_size=4)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    consumer.subscribe("mot/*/eos/*", codecs.EndOfStream)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)

    def produce():
        for f in range(300):
            producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", f, n=40))
        producer.publish(
            bus.eos_key("0000", "producer"),
            codecs.EndOfStream(producer.header(codecs.EndOfStream, "0000", -1), 300, ["0000"]),
        )

    thread = threading.Thread(target=produce)
    thread.start()
    kinds = []
    while not kinds or kinds[-1] != "mot3d.end_of_stream":
        received = consumer.receive(timeout=10)
        assert received is not None
        kinds.append(received.message.SCHEMA)
        time.sleep(0.0005)
    thread.join()
    assert kinds == ["mot3d.detections"] * 300 + ["mot3d.end_of_stream"]
    producer.close()
    consumer.close()


def test_liveliness_announces_nodes_and_close_removes_them(hub):
    watcher = bus.BusNode("watcher", hub)
    quiet = bus.BusNode("quiet", hub, announce=False)
    assert "quiet" not in watcher.alive_nodes()
    quiet.announce()
    watcher.wait_for(["quiet"], timeout=5)
    quiet.close()
    assert watcher.wait_gone(["quiet"], timeout=5)
    with pytest.raises(TimeoutError, match="never_started"):
        watcher.wait_for(["never_started"], timeout=0.3)
    watcher.close()


def test_health_messages_carry_the_counters(hub):
    hub_watcher = bus.open_client(hub)
    seen = []
    sub = hub_watcher.declare_subscriber(f"{bus.HEALTH_PREFIX}/*", lambda s: seen.append(s.payload.to_bytes()))
    node = bus.BusNode("counting", hub)
    node.rejected["non_finite"] = 2
    node.close()
    deadline = time.monotonic() + 5
    while not any(codecs.decode(codecs.Health, p).state == "stopping" for p in seen) and time.monotonic() < deadline:
        time.sleep(0.02)
    final = [codecs.decode(codecs.Health, p) for p in seen][-1]
    codecs.validate_against_schema(codecs.unpack(seen[-1]))
    assert final.node == "counting" and final.state == "stopping" and final.rejected == {"non_finite": 2}
    sub.undeclare()
    hub_watcher.close()


def test_keep_warm_runs_before_each_message_is_due_and_stops_when_they_stop(hub):
    """At 20 Hz, warming every 5 ms: the warm-ups run in the last quarter of each 50 ms interval
    (and up to three intervals after the last arrival), none right after an arrival, none once the
    messages have stopped for longer than that."""
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", hub)
    producer.wait_for(["consumer"], timeout=10)
    warmed_at = []

    def warm() -> bool:
        warmed_at.append(time.monotonic() - consumer.last_arrival)
        return True

    consumer.keep_warm(warm, 0.005)
    for f in range(40):  # 2 s at 20 Hz
        producer.publish(bus.detections_key("0000", "pointrcnn"), detections(producer, "0000", f))
        time.sleep(0.05)
    assert len(receive_all(consumer, 40)) == 40
    during = len(warmed_at)
    time.sleep(0.5)  # ten intervals without a message
    after = warmed_at[during:]
    assert 40 <= during <= 40 * 4  # 12.5 ms of each 50 ms interval: 2-3 warm-ups in each
    assert min(warmed_at) >= 0.75 * 0.045  # the interval learnt is 50 ms give or take the sleeps
    assert len(after) <= 30 and all(idle <= 3 * 0.06 for idle in after)  # up to 3 intervals, then nothing
    assert consumer.extra["warm_ups"] == len(warmed_at)
    producer.close()
    consumer.close()


PRODUCER_AT_20_HZ = """
import sys, time
import numpy as np
from pipeline import bus, codecs
producer = bus.BusNode("producer", sys.argv[1])
producer.wait_for(["consumer"], timeout=10)
for f in range(40):
    boxes = np.full((2, 7), 1.0)
    header = producer.header(codecs.Detections, "0000", f, source="pointrcnn")
    message = codecs.Detections(header, boxes=boxes, scores=np.ones(2), classes=["Car"] * 2)
    producer.publish(bus.detections_key("0000", "pointrcnn"), message)
    time.sleep(0.05)
producer.close()
"""


def test_no_warm_up_runs_while_the_next_message_is_due(hub):
    """A warm-up holds the interpreter (here a 2 ms busy loop, as tracking a frame does), so a
    message arriving during one waits for it: at 20 Hz from another process, the warm-ups keep out
    of the band around each expected arrival (without the band, 2 of each 7 ms of the window are
    warm-ups, and a quarter of the messages reach the process during one)."""
    consumer = bus.BusNode("consumer", hub)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    stamps, latencies = [], []

    def arrived(received: bus.Received) -> None:
        stamps.append(received.message.header.stamp_ns)
        latencies.append(time.time_ns() - stamps[-1])

    consumer.handle_on_arrival(arrived)
    warm_ups = []

    def warm() -> bool:
        start = time.time_ns()
        while time.time_ns() - start < 2_000_000:
            pass
        warm_ups.append((start, time.time_ns()))
        return True

    consumer.keep_warm(warm, 0.005)
    producer = subprocess.run(
        [sys.executable, "-c", PRODUCER_AT_20_HZ, hub], cwd=ROOT, capture_output=True, text=True, timeout=30
    )
    assert producer.returncode == 0, producer.stderr
    deadline = time.monotonic() + 5
    while len(stamps) < 40 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(stamps) == 40 and len(warm_ups) >= 40  # 37.5 to 47 ms of each interval: two or so each
    link = min(latencies)  # put, hub and link at their quickest: when a message reaches us at the earliest
    in_the_way = [s for s in stamps if any(a <= s + link <= b for a, b in warm_ups)]
    assert len(in_the_way) <= 4, (link, in_the_way)
    consumer.close()


def test_a_messages_traced_work_is_its_handling_threads_alone():
    """Zenoh's thread works on a frame (decoded at 1 ms, tracks put at 3-4 ms, back at 5 ms) while
    the main loop publishes health (a 2 ms put) and comes back to its loop: neither is the frame's."""
    ms = 1_000_000
    trace = bus.HopTrace()

    def other_thread(work) -> None:
        thread = threading.Thread(target=work)
        thread.start()
        thread.join()

    trace.received("mot3d.detections", 0, ms // 4, ms // 2, 1 * ms)
    other_thread(lambda: trace.published("mot3d.health", 7, int(1.5 * ms), int(1.5 * ms), int(3.5 * ms)))
    other_thread(lambda: trace.loop_returned(2 * ms))
    trace.published("mot3d.tracks", 0, 3 * ms, int(3.2 * ms), 4 * ms)
    trace.loop_returned(5 * ms)
    assert trace.samples["detections.work"] == [2 * ms]  # 1 -> 3 ms, nothing subtracted
    assert trace.samples["detections.after_output"] == [1 * ms]  # 4 -> 5 ms
    assert trace.samples["health.put"] == [2 * ms]  # the health message's own hops are still there


THREAD_STATES_SCRIPT = """
import os, sys, threading, time
from pipeline import bus, codecs
import numpy as np
if sys.argv[2] == "keep":
    bus.keep_callback_thread_states()
per_call = threading.local()  # bound to the thread state: a new one starts without the attribute
fresh, seen = [0], [0]
def handler(received):
    seen[0] += 1
    if not hasattr(per_call, "known"):
        per_call.known, fresh[0] = True, fresh[0] + 1
consumer = bus.BusNode("consumer", sys.argv[1])
consumer.handle_on_arrival(handler)
consumer.subscribe("mot/*/detections/*", codecs.Detections)
producer = bus.BusNode("producer", sys.argv[1])
producer.wait_for(["consumer"], timeout=10)
boxes = np.ones((1, 7))
for f in range(40):
    header = producer.header(codecs.Detections, "0000", f, source="pointrcnn")
    producer.publish(bus.detections_key("0000", "pointrcnn"), codecs.Detections(header, boxes, np.ones(1), ["Car"]))
deadline = time.monotonic() + 10
while seen[0] < 40 and time.monotonic() < deadline:
    time.sleep(0.01)
print(seen[0], fresh[0], flush=True)
os._exit(0)  # as a node process ends: the interpreter is not finalised
"""


@pytest.mark.parametrize("mode", ["keep", "default"])
def test_a_node_processs_callback_threads_keep_their_thread_state(hub, mode):
    """In a node process each zenoh thread keeps the Python thread state of its first callback
    (bus.keep_callback_thread_states); otherwise every callback gets a new one."""
    out = subprocess.run(
        [sys.executable, "-c", THREAD_STATES_SCRIPT, hub, mode], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    seen, fresh = map(int, out.stdout.split())
    assert seen == 40, out.stderr
    if mode == "keep":
        assert 1 <= fresh <= 8  # one per zenoh receive thread that delivered (ZENOH_RUNTIME: 8)
    else:
        assert fresh == 40


TX_POLICY_SCRIPT = """
import os, sys
from pipeline import bus
hub = bus.open_hub(sys.argv[1])
before = bus.batch_transmit_threads()  # a hub without a link has no transmit thread yet
client = bus.open_client(sys.argv[1])  # a node's session: its link starts the process's transmit thread
after = bus.batch_transmit_threads()
policies = {}
for tid in os.listdir("/proc/self/task"):
    name = open(f"/proc/self/task/{tid}/comm").read().strip()
    if name.startswith(("tx-", "rx-")):
        policies.setdefault(name[:3], set()).add(os.sched_getscheduler(int(tid)))
print(before, after, sorted(policies["tx-"]), sorted(policies["rx-"]), flush=True)
os._exit(0)
"""


@pytest.mark.parametrize("setting", [None, "normal"])
def test_zenohs_transmit_threads_are_batch_threads_unless_told_otherwise(setting):
    """Every session opened by the bus makes the process's zenoh transmit thread SCHED_BATCH (its
    receive threads keep the default policy); MOT3D_TX_SCHED=normal leaves it so."""
    env = {k: v for k, v in os.environ.items() if k != bus.TX_SCHED_ENV}
    if setting is not None:
        env[bus.TX_SCHED_ENV] = setting
    out = subprocess.run(
        [sys.executable, "-c", TX_POLICY_SCRIPT, bus.free_endpoint()],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        env=env,
    )
    before, after, tx, rx = out.stdout.split(" ", 3)
    assert rx.strip() == f"[{os.SCHED_OTHER}]", out.stderr
    if setting is None:
        assert (before, after, tx) == ("False", "True", f"[{os.SCHED_BATCH}]"), out.stderr
    else:
        assert (before, after, tx) == ("True", "True", f"[{os.SCHED_OTHER}]"), out.stderr


def test_the_local_endpoint_is_a_unix_socket_beside_a_loopback_hub_only():
    path = f"{tempfile.gettempdir()}/mot3d-hub-{os.getpid()}-7447.sock"
    assert bus.local_endpoint("tcp/127.0.0.1:7447") == f"unixsock-stream/{path}"
    for other in (
        "tcp/10.231.0.2:7447",
        "tls/127.0.0.1:7447",
        "tcp/localhost:7447",
        "tcp/127.0.0.1:x",
        "udp/127.0.0.1:1",
    ):
        assert bus.local_endpoint(other) is None, other


def test_a_hub_with_a_local_endpoint_serves_clients_on_both():
    """A launcher's nodes connect over the Unix socket, anything else over TCP: a message goes both
    ways between the two, and the socket file is gone with the hub."""
    tcp = bus.free_endpoint()
    local = bus.local_endpoint(tcp)
    hub = bus.open_hub(tcp, local=local)
    socket_file = Path(local.removeprefix("unixsock-stream"))
    assert socket_file.exists()
    sessions = {"tcp": bus.open_client(tcp), "unix": bus.open_client(local)}
    got = {name: [] for name in sessions}
    subscribers = [
        session.declare_subscriber(
            f"test/to_{name}", lambda sample, name=name: got[name].append(sample.payload.to_bytes())
        )
        for name, session in sessions.items()
    ]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not all(got.values()):
        sessions["tcp"].put("test/to_unix", b"from tcp")
        sessions["unix"].put("test/to_tcp", b"from unix")
        time.sleep(0.05)
    assert got["unix"][0] == b"from tcp" and got["tcp"][0] == b"from unix", got
    for subscriber in subscribers:
        subscriber.undeclare()
    for session in sessions.values():
        session.close()
    hub.close()
    assert not socket_file.exists()
