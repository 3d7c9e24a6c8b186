"""The one place that opens Zenoh sessions and moves mot3d messages over them.

Topology: the launcher runs the hub, a router-mode session listening on `endpoint`
(default tcp/127.0.0.1:7447); every node is a client session connected to it. On loopback the hub
also listens on a Unix socket (`local_endpoint`), which the nodes its launcher starts connect to
instead. Multicast scouting is off, so only the configured endpoint is used (set it to reach a hub
on another host).

Delivery. `reliable=True` publishers use RELIABLE + BLOCK: nothing is dropped and a publisher
waits when a subscriber is slow — every subscriber of that key then goes at the pace of the
slowest one. Reliable subscriptions feed a bounded inbox that blocks when full, which is what
makes the back-pressure reach the publisher. `reliable=False` publishers use DROP and
best-effort subscriptions drop what does not fit their inbox (counted in health as
`dropped`). Every publisher stamps a sequence number; `BusNode.receive` counts gaps (messages a
sequence number says were missed) and resets (a publisher that restarted) per publisher session
(the zenoh source of a sample when it has one, else its key), reported per key.

Edge checks. `receive` refuses a payload over its message type's `MAX_BYTES` before unpacking it,
decodes it, then applies `pipeline.guards.EdgeGuard` (well-formed but wrong: sizes, keys, frame
ranges, duplicates, classes, ends of stream); a rejected message is counted by reason, logged at
most once per reason per second, and is not counted as a gap.

Recovery. Every plain publisher gives its samples its zenoh id as source (`source_info`: the
publisher session, with the sequence number). Messages a restarted consumer needs again
(`CACHED_SCHEMAS`: detections, poses, ground truth, tracks, starts and ends of streams, source
switches) are also kept, the last CACHE_SAMPLES per publisher, and answered on request
(pipeline/recovery.py). A node the launcher restarted (MOT3D_RESTARTS > 0) catches up on each
subscription: it takes the cached messages first, then the live ones, without a gap or a
duplicate, into an unbounded inbox (the backlog is bounded by the caches). (zenoh-ext's advanced
subscriber offers history too, but a live sample that overtakes the history of a publisher it
detects late makes it drop that history: it lost the first 73 frames of a stream in a test here.)

Stalls. A process that is stopped (SIGSTOP, a debugger) neither reads nor answers keep-alives;
zenoh closes such a session after its lease (10 s by default), and a BLOCK publisher waiting on a
full queue gives up after 5 s, closing the session too, so a consumer stopped for 15 s lost what
was published meanwhile. Both are LEASE_S here (a multi-host launch file's `lease_s` replaces the
lease: there a silent host is lost sooner): a stall shorter than that only pauses the pipeline
(back-pressure), and nothing is lost.

Shared memory is off. Zenoh's implicit shared-memory transport (on by default since 1.x for
messages over 3 kB between processes of one host) reuses buffers of a 16 MB pool; with a
subscriber holding messages back (BLOCK back-pressure) on a loaded machine, `mot3d bench record`
found point clouds in the recording overwritten by later ones (sequence numbers from the future,
undecodable payloads) in about half the runs. With it off, every run records every message.

Logs. Zenoh's own log goes to stdout only when RUST_LOG is set; node stdout is for node logs.

Callback threads. Zenoh calls a subscription's callback on one of its own threads, which has no
Python thread state: for each call the binding creates one and deletes it after, and CPython 3.11
gives each new thread state a fresh frame stack (a mapped chunk, unmapped with it). In a node
process, whose interpreter is never finalised (pipeline/node_process.py ends with os._exit), each
such thread keeps the thread state of its first callback for good (`keep_callback_thread_states`):
a sample then costs its subscriber 14 us of CPU instead of 21 us (an empty callback, 2.5 kB, here).

Transmit threads. Zenoh sends what a process publishes from its transmit thread (`tx-0`), which
the publishing thread wakes for every message. Woken as an ordinary thread, it preempts the
thread that woke it, or whatever runs on the other core, to send that one message, and the
receiver is woken for each. As SCHED_BATCH (Linux: a thread that never preempts on waking; it still
gets its fair share of the CPU) it sends when a core comes free, by then often several messages in
one write: flat out with the evaluator, median 2,602 frames/s against 2,165 (six alternating
pairs, faster in each; the hub's CPU per frame 66-120 us against 110-156), and at 10 Hz the same
latency (three pairs with the evaluator, three without; docs/latency.md, "The evening round").
The same for zenoh's other threads gave nothing more. Every session this module opens does so
(`batch_transmit_threads`; the hub's thread starts with its first link, so a launcher applies it
once its nodes connect); MOT3D_TX_SCHED=normal leaves the threads as they are.

Tracing (`--trace`, `BusNode(trace=True)`): `HopTrace` times each hop of a message through the
node — stamp -> zenoh callback, callback -> the loop, decode, the node's work, encode, put — and the
final health message carries the p50 / p99 of each (`extra` keys `trace.<message>.<hop>.*`).
"""

from __future__ import annotations

import ctypes
import functools
import gc
import itertools
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass

from pipeline import cadence, codecs, guards, recovery
from pipeline.config import DEFAULT_ENDPOINT, add_arguments, from_namespace
from pipeline.logs import RateLimitedLog

ALIVE_PREFIX = "mot/@alive"
HEALTH_PREFIX = "mot/@health"
METRICS_PREFIX = "mot/@metrics"
FLUSH_PREFIX = "mot/@flush"  # queried (nobody answers) to know the hub routed all we published
RUN_STREAM = "@all"  # header.stream of run-wide messages (health, metrics)
HEALTH_PERIOD_S = 1.0
# why a node may come up late the first time: the error of a wait for it (BusNode.wait_for) says so
SLOW_START_HINT = (
    "a node's first start after its compiled code changed compiles it before it announces itself "
    "(the tracker's kernels take about a minute here); `mot3d compile` does that once, ahead"
)
RESTARTS_ENV = "MOT3D_RESTARTS"  # set by the launcher: how many times this node was restarted
LAUNCHER_PID_ENV = "MOT3D_LAUNCHER_PID"  # set by the launcher: a node whose launcher died stops
STOP_GRACE_S = 10.0  # after SIGTERM (or its launcher's death), a node still running is ended hard
CACHED_SCHEMAS = frozenset(
    cls.SCHEMA
    for cls in (
        codecs.Detections,
        codecs.EgoPose,
        codecs.GroundTruth,
        codecs.Tracks,
        codecs.StreamStart,
        codecs.EndOfStream,
        codecs.SourceSwitch,
    )
)
BUS_CONFIG_ENV = (
    "MOT3D_BUS_CONFIG"  # set by the launcher: JSON {zenoh config key: value} (TLS, lease; pipeline/hosts.py)
)

TX_SCHED_ENV = "MOT3D_TX_SCHED"  # "normal": zenoh's transmit threads keep the default policy (see above)
TX_THREAD_PREFIX = "tx-"  # zenoh's transmit threads are named tx-0, tx-1, ... (its runtime "tx")

log = logging.getLogger("mot3d.bus")


def detections_key(stream: str, source: str) -> str:
    return f"mot/{stream}/detections/{source}"


def groundtruth_key(stream: str) -> str:
    return f"mot/{stream}/groundtruth"


def pose_key(stream: str, source: str) -> str:
    return f"mot/{stream}/pose/{source}"


def points_key(stream: str) -> str:
    return f"mot/{stream}/points"


def tracks_key(stream: str) -> str:
    return f"mot/{stream}/tracks"


def eos_key(stream: str, source: str) -> str:
    return f"mot/{stream}/eos/{source}"


def start_key(stream: str, source: str) -> str:
    return f"mot/{stream}/start/{source}"


# A BLOCK message waits on zenoh's receive thread of the link it arrived on, so a router with
# as many blocked links as receive threads (2 by default) stops routing at all: the pipeline
# deadlocks when two consumers fall behind at once. More threads than links avoid it.
ZENOH_RUNTIME = "(rx: (worker_threads: 8))"
# How long a peer may be silent (a stopped process: SIGSTOP, a debugger, a swapped-out machine) or a
# BLOCK message may wait for room before zenoh closes the session (defaults 10 s and 5 s).
LEASE_S = 60.0


def _zenoh():
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    import zenoh

    if os.environ.get("RUST_LOG"):
        zenoh.try_init_log_from_env()
    return zenoh


def _config(mode: str, endpoint: str, extra: dict | None = None):
    """`extra`: more zenoh config entries (key path -> value), after those of $MOT3D_BUS_CONFIG."""
    zenoh = _zenoh()
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")  # see the module docstring
    config.insert_json5("transport/link/tx/lease", json.dumps(int(LEASE_S * 1000)))  # see "Stalls" above
    config.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close", json.dumps(int(LEASE_S * 1e6))
    )
    # timestamps order the latest-value caches (zenoh.ext's AdvancedPublisher needs them)
    config.insert_json5("timestamping/enabled", json.dumps({"router": True, "peer": True, "client": True}))
    # a 2.5 MB scan is ~40 batches: room for 16 of them in a link's queue (zenoh's most; default 2)
    # and reads of up to 4 MB cut its two hops (client -> hub -> client) from 7.1-8.1 to 5.6-6.4 ms
    config.insert_json5("transport/link/tx/queue/size/data", "16")
    config.insert_json5("transport/link/rx/buffer_size", str(4 * 1024 * 1024))
    if mode == "router":
        config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    else:
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    for key, value in {**json.loads(os.environ.get(BUS_CONFIG_ENV) or "{}"), **(extra or {})}.items():
        config.insert_json5(key, json.dumps(value))
    return config


def open_hub(endpoint: str = DEFAULT_ENDPOINT, extra: dict | None = None, local: str | None = None):
    """The router session every node connects to. Listening when this returns; an endpoint it
    cannot listen on (port taken, unknown address) is an InputError naming it. With `local`
    (`local_endpoint`), it also listens there, for the nodes its own launcher starts."""
    from pipeline.errors import InputError

    zenoh = _zenoh()
    listen = {"listen/endpoints": [endpoint, local]} if local else {}
    try:
        return zenoh.open(_config("router", endpoint, {**(extra or {}), **listen}))
    except zenoh.ZError as exc:
        raise InputError(f"the hub cannot listen on {endpoint}: {zenoh_reason(exc)}") from None


def open_hub_for_local_nodes(endpoint: str, extra: dict | None = None):
    """`open_hub` for a launcher's own nodes: the hub, listening on `local_endpoint` too when
    there is one, and the endpoint those nodes connect to (that socket, else `endpoint`)."""
    local = local_endpoint(endpoint)
    return open_hub(endpoint, extra, local=local), local or endpoint


def local_endpoint(endpoint: str) -> str | None:
    """A Unix socket beside a hub's loopback TCP endpoint, for the nodes on its own host that its
    launcher starts (None for any other endpoint). Why: flat out, the TCP loopback stack was most
    of the hub's CPU and a good part of each node's (docs/latency.md); over a Unix socket the
    same messages cost less in the kernel. Anything else (an external detector, the monitor, a
    node started by hand) still connects over TCP, and a multi-host run keeps its TLS links. The
    path names this process and the port, so no earlier run's socket file is in the way."""
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    if not endpoint.startswith("tcp/") or host != "127.0.0.1" or not port.isdigit():
        return None
    import tempfile

    return f"unixsock-stream/{tempfile.gettempdir()}/mot3d-hub-{os.getpid()}-{port}.sock"


def zenoh_reason(exc: Exception) -> str:
    """A zenoh error's text for a user: without the Rust source location zenoh appends
    (" at /root/.cargo/.../orchestrator.rs:447.")."""
    return str(exc).split(" at /", 1)[0].strip()


def open_client(endpoint: str = DEFAULT_ENDPOINT, extra: dict | None = None):
    session = _zenoh().open(_config("client", endpoint, extra))
    batch_transmit_threads()  # its link to the hub is up: the transmit thread exists
    return session


_transmit_threads_done = False


def batch_transmit_threads() -> bool:
    """Make this process's zenoh transmit threads SCHED_BATCH (see "Transmit threads" above),
    unless $MOT3D_TX_SCHED is "normal"; True once nothing is left to do (zenoh starts them with the
    process's first link and keeps them, so one call after that suffices). A system without the
    policy, or a thread that refuses it, is left as it is (logged at debug level)."""
    global _transmit_threads_done
    if _transmit_threads_done or os.environ.get(TX_SCHED_ENV) == "normal" or not hasattr(os, "SCHED_BATCH"):
        return True
    tids = transmit_threads()
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
        except OSError as exc:
            log.debug("zenoh's transmit thread %d keeps its policy: %s", tid, exc)
    _transmit_threads_done = bool(tids)
    return _transmit_threads_done


def transmit_threads() -> list[int]:
    """The thread ids of this process's zenoh transmit threads (Linux; none elsewhere)."""
    tids = []
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return tids
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                if f.read().startswith(TX_THREAD_PREFIX):
                    tids.append(int(tid))
        except OSError:
            continue  # a thread that ended meanwhile
    return tids


def free_endpoint() -> str:
    """A tcp endpoint on 127.0.0.1 with a port that is free right now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _zenoh_ext():
    _zenoh()
    import zenoh.ext

    return zenoh.ext


def latest_subscriber(session, key_expr: str, callback):
    """A subscriber that also gets, at once, the last message of every latest-value publisher
    (`Publisher(latest=True)`) already publishing on `key_expr`: a late joiner's view."""
    ext = _zenoh_ext()
    return ext.declare_advanced_subscriber(
        session, key_expr, callback, history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
    )


def delivery_options(reliable: bool) -> dict:
    """declare_publisher options: RELIABLE + BLOCK (lossless) or BEST_EFFORT + DROP."""
    zenoh = _zenoh()
    if reliable:
        return dict(congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
    return dict(congestion_control=zenoh.CongestionControl.DROP, reliability=zenoh.Reliability.BEST_EFFORT)


_kept_thread_states: set[int] | None = None  # zenoh threads that keep theirs (None: none do)


def keep_callback_thread_states() -> None:
    """From now on, every zenoh thread that calls a subscription's callback keeps its Python thread
    state (see "Callback threads" above). Only for a process that ends without finalising the
    interpreter (pipeline/node_process.py): at finalisation a kept thread state would be freed
    under its thread. Subscriptions declared before this call do not."""
    global _kept_thread_states
    _kept_thread_states = set()


def _keep_thread_state(kept: set[int]) -> None:
    """In a callback, on zenoh's thread: the thread's first call takes the GIL state once more and
    never gives it back, so that its thread state outlives each call."""
    ident = threading.get_ident()
    if ident not in kept:
        kept.add(ident)
        ctypes.pythonapi.PyGILState_Ensure()


class Publisher:
    """Publishes messages of one type on one key; stamps the per-publisher sequence number.
    `latest=True` keeps the last message in a cache (zenoh.ext's AdvancedPublisher) that answers
    subscribers joining later (`latest_subscriber`): the monitor shows health and metrics at once.
    Otherwise each sample gets its source (this publisher's zenoh id and the sequence number), and
    with `cache` (recovery.MessageCache) what it sent is kept for restarted consumers. With a
    `trace`, times the encoding and the put of each message."""

    def __init__(
        self,
        session,
        key: str,
        reliable: bool,
        latest: bool = False,
        trace: HopTrace | None = None,
        cache: bool = False,
    ):
        self.key = key
        self.seq = 0
        self.trace = trace
        self.cache = None
        self._source = None  # zenoh.SourceInfo with this publisher's id, for a sequence number
        self._next_source = None  # the next sample's, made after the one before went out
        if latest:
            ext = _zenoh_ext()
            self._publisher = ext.declare_advanced_publisher(
                session, key, cache=ext.CacheConfig(1), publisher_detection=True, **delivery_options(reliable)
            )
        else:
            self._publisher = session.declare_publisher(key, **delivery_options(reliable))
            pid = self._publisher.id
            self._source = functools.partial(_zenoh().SourceInfo, pid)
            self._next_source = self._source(self.seq)
            if cache:
                self.cache = recovery.MessageCache(key, f"{pid.zid}/{pid.eid}")  # as guards.sample_session reads it

    def put(self, message: codecs.Message) -> bytes:
        message.header = message.header.with_seq(self.seq)
        start = time.time_ns() if self.trace is not None else 0
        payload = codecs.encode(message)
        self._send(message.SCHEMA, payload, message.header.stamp_ns, start)
        return payload

    def put_prepared(self, prepared: codecs.Prepared, stamp_ns: int) -> None:
        """Publish a message encoded beforehand (codecs.prepare), stamped `stamp_ns` now: only
        the stamp and the sequence number are written (traced as an encode of ~0)."""
        start = time.time_ns() if self.trace is not None else 0
        self._send(prepared.schema, prepared.stamped(stamp_ns, self.seq), stamp_ns, start)

    def _send(self, schema: str, payload: bytes | bytearray, stamp_ns: int, start: int) -> None:
        encoded = time.time_ns() if self.trace is not None else 0
        sent = self._put(payload) if self.cache is None else self.cache.send_and_add(self._put, payload)
        if self.trace is not None:
            self.trace.published(schema, stamp_ns, start, encoded, sent)
        self.seq += 1
        if self._source is not None:  # the next message's source, made now rather than on its way
            self._next_source = self._source(self.seq)

    def _put(self, payload: bytes | bytearray) -> int:
        """Put `payload`; when it returned (ns, traced only; else 0)."""
        if self._source is None:
            self._publisher.put(payload)
        else:
            self._publisher.put(payload, source_info=self._next_source)
        return time.time_ns() if self.trace is not None else 0

    def undeclare(self) -> None:
        self._publisher.undeclare()


@dataclass
class Received:
    key: str
    message: codecs.Message


class HopTrace:
    """Where a node's share of the latency goes, per message type and hop (on with `--trace`).

    Hops of a received message `<kind>` (the schema name without `mot3d.`):
      <kind>.stamp_to_callback  header.stamp_ns -> our zenoh callback (publisher's encode + put,
                                the hub, the link; both clocks are this host's wall clock)
      <kind>.callback_to_loop   callback -> the node's loop took it: the payload copied out of
                                zenoh (0.6 ms for a 2.5 MB scan) and the wait for the loop
      <kind>.decode             msgpack and the codec's structural checks
      <kind>.work               the loop's work on it (handle and tick) up to the put of its
                                output (the first message it publishes with the input's stamp:
                                a frame's tracks, a scan's pose), or, with none, until it asked
                                for the next message; minus the encode and put of what it
                                published meanwhile
      <kind>.after_output       after that output, what it still did until it asked for the
                                next message (the tracker's snapshots), minus encodes and puts:
                                off the latency path
    and of a published message:
      <kind>.encode, <kind>.put codecs.encode, zenoh's put (a BLOCK publisher waits here)
      <kind>.stamp_to_put       header.stamp_ns -> put returned (for a message that carries its
                                input's stamp, as tracks do: the whole path up to and through us)
    and `cpu_s`, the process's CPU time from its first message on (start-up left out).
    A message's work is its handling thread's: what another thread publishes meanwhile (the
    main loop's health while zenoh's thread tracks a frame) is neither subtracted from it nor
    its output, and another thread's return to its loop does not end it.
    Recording costs a few clock reads and list appends per message; `summary()` (the final health
    message's extra: trace.<hop>.p50_ms / .p99_ms / .max_ms / .n, trace.cpu_s) computes the percentiles."""

    def __init__(self):
        self.samples: dict[str, list[int]] = defaultdict(list)  # hop -> durations in ns
        self._handling: tuple[str, int, int] | None = None  # (kind, decoded at, stamp) of the message in hand
        self._handler = 0  # the thread that has it in hand (threading.get_ident)
        self._published_ns = 0  # encode + put since it was decoded, or since its output's put
        self._output_put_ns = 0  # when the put of its output returned (0: none yet)
        self._cpu_start: float | None = None  # process CPU time at the first message

    def _started(self) -> None:
        if self._cpu_start is None:
            self._cpu_start = time.process_time()

    @staticmethod
    def kind(schema: str) -> str:
        return schema.split(".", 1)[-1]

    def received(self, schema: str, stamp_ns: int, callback_ns: int, loop_ns: int, decoded_ns: int) -> None:
        self._started()
        kind = self.kind(schema)
        self.samples[f"{kind}.stamp_to_callback"].append(callback_ns - stamp_ns)
        self.samples[f"{kind}.callback_to_loop"].append(loop_ns - callback_ns)
        self.samples[f"{kind}.decode"].append(decoded_ns - loop_ns)
        self._handling, self._published_ns, self._output_put_ns = (kind, decoded_ns, stamp_ns), 0, 0
        self._handler = threading.get_ident()

    def loop_returned(self, now_ns: int) -> None:
        """The loop asks for the next message: the one in hand has been worked on (if this
        thread has it in hand)."""
        if self._handling is not None and threading.get_ident() == self._handler:
            kind, decoded_ns, _ = self._handling
            if self._output_put_ns:
                self.samples[f"{kind}.after_output"].append(now_ns - self._output_put_ns - self._published_ns)
            else:
                self.samples[f"{kind}.work"].append(now_ns - decoded_ns - self._published_ns)
            self._handling = None

    def published(self, schema: str, stamp_ns: int, start_ns: int, encoded_ns: int, put_ns: int) -> None:
        self._started()
        kind = self.kind(schema)
        self.samples[f"{kind}.encode"].append(encoded_ns - start_ns)
        self.samples[f"{kind}.put"].append(put_ns - encoded_ns)
        self.samples[f"{kind}.stamp_to_put"].append(put_ns - stamp_ns)
        handling = self._handling
        if handling is None or threading.get_ident() != self._handler:
            return  # not published while working on a message (or by another thread)
        if not self._output_put_ns and stamp_ns == handling[2]:  # its output
            self.samples[f"{handling[0]}.work"].append(start_ns - handling[1] - self._published_ns)
            self._output_put_ns, self._published_ns = put_ns, 0
        else:
            self._published_ns += put_ns - start_ns

    def summary(self) -> dict[str, float]:
        import numpy as np

        out: dict[str, float] = {}
        if self._cpu_start is not None:
            out["trace.cpu_s"] = time.process_time() - self._cpu_start
        for hop, values in sorted(self.samples.items()):
            ms = np.asarray(values, dtype=np.float64) / 1e6
            p50, p99 = np.percentile(ms, [50, 99])
            out.update(
                {
                    f"trace.{hop}.p50_ms": float(p50),
                    f"trace.{hop}.p99_ms": float(p99),
                    f"trace.{hop}.max_ms": float(ms.max()),
                    f"trace.{hop}.n": len(ms),
                }
            )
        return out


class BusNode:
    """A node's bus endpoint: one client session, its liveliness token, typed publishers and
    subscriptions, the health counters, and the periodic health message."""

    def __init__(
        self,
        name: str,
        endpoint: str = DEFAULT_ENDPOINT,
        inbox_size: int = 256,
        session=None,
        announce: bool = True,
        trace: bool = False,
        recover: bool | None = None,
    ):
        """`announce=False`: the liveliness token is declared only by `announce()`, which a node
        calls once it subscribed (and warmed up), so that whoever waits for it loses nothing.
        `trace`: time every hop (HopTrace), reported in the final health message. `recover`
        (default: when the launcher restarted this node): each subscription first takes the
        publishers' cached messages (see the module docstring)."""
        self.name = name
        self.trace = HopTrace() if trace else None
        self.session = session if session is not None else open_client(endpoint)
        self.started = time.monotonic()
        self.restarts = int(os.environ.get(RESTARTS_ENV, "0"))
        self.recover = self.restarts > 0 if recover is None else recover
        self.inbox: queue.Queue = queue.Queue(maxsize=0 if self.recover else inbox_size)
        self.received: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.gaps: dict[str, int] = {}
        self.publisher_resets: dict[str, int] = {}
        self.extra: dict[str, float] = {}
        self.guard = guards.EdgeGuard()
        self._last_seq: dict[tuple, tuple[int, str]] = {}  # (key, session) -> (seq, header.source)
        self._rejected_since: dict[tuple, int] = {}  # (key, session) -> rejected since its last accepted
        self._closing = False
        self.last_arrival = 0.0  # monotonic time of the last sample (zenoh's thread)
        self._cache_queryable: recovery.CacheQueryable | None = None
        self.keys_seen: set[str] = set()  # every key a sample arrived on (in zenoh's thread, in arrival order)
        self._rejections = RateLimitedLog(log)  # one line per reason per second, however many arrive
        self._publishers: dict[str, Publisher] = {}
        self._subscribers = []
        self.handling = threading.Lock()  # held while a message is handled (and while the loop ticks)
        self._on_arrival = None  # see handle_on_arrival
        self._handler_error: BaseException | None = None
        self._next_health = 0.0
        self._health = Publisher(self.session, f"{HEALTH_PREFIX}/{name}", reliable=True, latest=True)
        self._token = None
        if announce:
            self.announce()

    def count(self, counter: str, n: float = 1) -> None:
        """Add `n` to one of the health message's `extra` counters (the node's own events)."""
        self.extra[counter] = self.extra.get(counter, 0) + n

    def announce(self) -> None:
        """Declare this node's liveliness token mot/@alive/<name> (once)."""
        if self._token is not None:
            return
        self._token = self.session.liveliness().declare_token(f"{ALIVE_PREFIX}/{self.name}")

    # -- publishing ------------------------------------------------------------------------
    def header(
        self,
        cls: type,
        stream: str,
        frame: int,
        stamp_ns: int | None = None,
        frame_id: str | None = None,
        source: str | None = None,
    ) -> codecs.Header:
        """`source`: header.source when it is not this node's name (schemas/README.md section 5:
        a detections message carries the source chunk of its key)."""
        return codecs.Header(
            cls.SCHEMA,
            cls.VERSION,
            stream,
            frame,
            time.time_ns() if stamp_ns is None else stamp_ns,
            0,
            source or self.name,
            frame_id or cls.FRAME_ID or "none",
        )

    def publish(self, key: str, message: codecs.Message, reliable: bool = True, latest: bool = False) -> None:
        self._publisher(key, message.SCHEMA, reliable, latest).put(message)
        self.published[message.SCHEMA] = self.published.get(message.SCHEMA, 0) + 1

    def publish_prepared(self, key: str, prepared: codecs.Prepared, stamp_ns: int) -> None:
        """Publish a message encoded beforehand (codecs.prepare), reliably, stamped `stamp_ns`."""
        self._publisher(key, prepared.schema, True, False).put_prepared(prepared, stamp_ns)
        self.published[prepared.schema] = self.published.get(prepared.schema, 0) + 1

    def declare_publisher(self, key: str, cls: type, reliable: bool = True, latest: bool = False) -> None:
        """Declare the publisher of `key` now, with the options its `publish` will use, instead of
        with its first message: a declaration takes about 0.3 ms here, and a node that knows a
        stream's keys when the stream is announced keeps it off that stream's first frame."""
        self._publisher(key, cls.SCHEMA, reliable, latest)

    def _publisher(self, key: str, schema: str, reliable: bool, latest: bool) -> Publisher:
        """The key's publisher, declared with its first message."""
        publisher = self._publishers.get(key)
        if publisher is None:
            cache = schema in CACHED_SCHEMAS
            publisher = self._publishers[key] = Publisher(self.session, key, reliable, latest, self.trace, cache)
            if publisher.cache is not None:
                if self._cache_queryable is None:
                    self._cache_queryable = recovery.CacheQueryable(self.session, self.name)
                self._cache_queryable.caches.append(publisher.cache)
        return publisher

    # -- subscribing -----------------------------------------------------------------------
    def subscribe(self, key_expr: str, cls: type, reliable: bool = True) -> None:
        """Deliver messages matching `key_expr` to `receive`, decoded as `cls` (or, once
        `handle_on_arrival` set a handler, to that handler). A reliable subscription blocks
        zenoh's delivery while the inbox is full (back-pressure; released when the node closes); a
        best-effort one drops what does not fit. A payload over `cls.MAX_BYTES` is not even
        copied: it is rejected by its size. A recovering node first takes the publishers' cached
        messages (pipeline/recovery.py)."""
        inbox = self.inbox
        traced = self.trace is not None
        limit = cls.MAX_BYTES
        keys_seen = self.keys_seen

        def deliver(item) -> None:
            if self._on_arrival is not None and self._handle_now(item):
                return
            if reliable:
                while not self._closing:
                    try:
                        inbox.put(item, timeout=0.5)
                        return
                    except queue.Full:
                        continue
                return
            try:
                inbox.put_nowait(item)
            except queue.Full:
                self.count("dropped")

        catch_up = None
        if self.recover:
            catch_up = recovery.CatchUp(
                deliver,
                _sequence_number,
                make_item=lambda key, payload, session: (key, cls, payload, 0, session),
                describe=lambda item: (item[0], item[4], item[2]),
            )

        kept = _kept_thread_states

        def on_sample(sample) -> None:
            callback_ns = time.time_ns() if traced else 0
            if kept is not None:
                _keep_thread_state(kept)
            self.last_arrival = time.monotonic()
            key, payload = str(sample.key_expr), sample.payload
            size = len(payload)
            keys_seen.add(key)
            data = payload.to_bytes() if size <= limit else size
            item = (key, cls, data, callback_ns, guards.sample_session(sample))
            if catch_up is not None and catch_up.hold(item):
                return
            deliver(item)

        # indirect=False runs the callback on zenoh's network thread: samples of all our
        # subscriptions enter the inbox (or the handler) in arrival order (zenoh-python's default
        # gives each callback its own thread, which reorders messages across key expressions), and
        # a full inbox (a handler still busy) stalls the link, which is the back-pressure a BLOCK
        # publisher waits on.
        handler = _zenoh().handlers.Callback(on_sample, indirect=False)
        self._subscribers.append(self.session.declare_subscriber(key_expr, handler))
        if catch_up is not None:
            cached, live = catch_up.run(self.session, key_expr)
            self.count("recovered_messages", cached)
            log.info("caught up on %s: %d cached message(s), then %d live", key_expr, cached, live)

    def handle_on_arrival(self, handler) -> None:
        """Hand every valid message to `handler(received)` on zenoh's thread as it arrives,
        under `self.handling`, instead of queueing it for `receive`: the message goes from the
        network to the node's work without a thread switch (the wake-up of another thread is a
        scheduling delay, long on a loaded machine). What `handler` raises is raised by the next
        `receive` in the node's own thread, and no further message is handed to it. None: queue
        messages for `receive` again."""
        with self.handling:
            self._on_arrival = handler

    def keep_warm(self, warm, period_s: float) -> None:
        """Call `warm()` every `period_s` while the node idles before its next message is due
        (`cadence.ArrivalCadence`: from 0.75 to 3 of its usual interval after the last arrival,
        but not in the band around the expected arrival, where a warm-up would delay the message),
        from a thread of its own, until the node closes: a node whose work is idle between frames
        runs it on scratch data so that the next frame finds that work's code and data in the
        CPU's caches. On this host a frame after 100 ms idle took 1.0 ms to track, 0.44 ms with a
        warm-up every 5 ms (docs/latency.md). Flat out nothing is idle and it does not run;
        once a stream pauses or ends it stops until the next message.
        `warm` must not touch the node's state; it yields the interpreter between its steps
        (`time.sleep(0)`), where an arriving message may take it (CPython does not promise the
        hand-over: in the pipeline half the frames that arrived during a warm-up waited for all
        of it, hence the quiet band), and returns whether it had something to warm (counted in
        the health extra `warm_ups`). Its first error is logged and ends the warming."""

        def loop() -> None:
            arrivals = cadence.ArrivalCadence(period_s)
            while not self._closing:
                time.sleep(arrivals.wait(time.monotonic()))
                arrivals.observe(self.last_arrival)
                start = time.monotonic()
                if self._closing or not arrivals.due(start):
                    continue
                try:
                    warmed = warm()
                except Exception:
                    log.exception("keep-warm stopped")
                    return
                arrivals.job_took(time.monotonic() - start)
                if warmed:
                    self.count("warm_ups")

        threading.Thread(target=loop, name="keep-warm", daemon=True).start()

    def wake(self) -> None:
        """Make a `receive` waiting in another thread return (None) now."""
        try:
            self.inbox.put_nowait(None)
        except queue.Full:
            pass  # it has something to return anyway

    def _handle_now(self, item) -> bool:
        """On zenoh's thread: the handler's turn for `item` (False: there is no handler any more)."""
        with self.handling:
            handler = self._on_arrival
            if handler is None:
                return False
            received = self._accept(*item)
            if received is not None:
                try:
                    handler(received)
                except BaseException as exc:  # re-raised in the node's thread by receive()
                    self._on_arrival, self._handler_error = None, exc
                    self.wake()
                if self.trace is not None:
                    self.trace.loop_returned(time.time_ns())
        return True

    def receive(self, timeout: float) -> Received | None:
        """Next valid message, or None after `timeout` seconds without one (or when woken).
        Malformed payloads are counted in health, logged (one line per reason per second) and
        skipped. Publishes health when due."""
        if self.trace is not None:
            self.trace.loop_returned(time.time_ns())
        deadline = time.monotonic() + timeout
        while True:
            self.maybe_publish_health()
            try:
                item = self.inbox.get(timeout=max(0.0, min(deadline - time.monotonic(), HEALTH_PERIOD_S)))
            except queue.Empty:
                if time.monotonic() >= deadline:
                    return None
                continue
            if item is None:  # wake()
                if self._handler_error is not None:
                    error, self._handler_error = self._handler_error, None
                    raise error
                return None
            received = self._accept(*item)
            if received is not None:
                return received

    def _accept(self, key: str, cls: type, payload, callback_ns: int, session) -> Received | None:
        """Decode a payload taken in and apply the edge checks (pipeline/guards.py); None if it is
        rejected (counted by reason, logged at most once per reason per second); else count it and
        check its sequence number (per publisher session). `payload` is the size of one over
        `cls.MAX_BYTES`, which is rejected unread."""
        loop_ns = time.time_ns() if self.trace is not None else 0
        try:
            if isinstance(payload, int):
                raise codecs.MessageError(
                    "too_large", f"payload of {payload} bytes, over the {cls.MAX_BYTES} of a {cls.SCHEMA}"
                )
            message = codecs.decode(cls, payload)
            self.guard.check(key, message, session)
        except codecs.MessageError as exc:
            self.reject(exc.reason, f"rejected a message on {key}: {exc}")
            self._rejected_since[(key, session)] = self._rejected_since.get((key, session), 0) + 1
            return None
        if self.trace is not None:
            self.trace.received(cls.SCHEMA, message.header.stamp_ns, callback_ns, loop_ns, time.time_ns())
        self.received[cls.SCHEMA] = self.received.get(cls.SCHEMA, 0) + 1
        self._check_sequence(key, session, message.header)
        return Received(key, message)

    def reject(self, reason: str, text: str) -> None:
        """Count a rejected message (or request) by reason and log it (rate-limited)."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self._rejections.warning(reason, "%s", text)

    def _check_sequence(self, key: str, session, header: codecs.Header) -> None:
        """Per publisher session on `key`: a jump is a gap (less the messages of that session we
        rejected), a step back or a new session of the same producer is a publisher restart."""
        seq, source = header.seq, header.source
        last, _ = self._last_seq.get((key, session), (-1, None))
        skipped = self._rejected_since.pop((key, session), 0)
        if last < 0 and session is not None:  # a new session: the producer's earlier one on this key?
            earlier = [s for (k, other), (_, s) in self._last_seq.items() if k == key and other != session]
            if source in earlier:
                self.publisher_resets[key] = self.publisher_resets.get(key, 0) + 1
                self._rejections.warning("restart", "publisher %s of %s restarted (a new session)", source, key)
        missing = seq - last - 1 - skipped
        if missing > 0:
            self.gaps[key] = self.gaps.get(key, 0) + missing
            self._rejections.warning(
                "gap", "gap on %s: %d message(s) missing before sequence number %d", key, missing, seq
            )
        elif seq <= last:
            self.publisher_resets[key] = self.publisher_resets.get(key, 0) + 1
            self._rejections.warning(
                "restart", "publisher of %s restarted (sequence number %d after %d)", key, seq, last
            )
        self._last_seq[(key, session)] = (seq, source)

    # -- liveliness ------------------------------------------------------------------------
    def alive_nodes(self) -> set[str]:
        replies = self.session.liveliness().get(f"{ALIVE_PREFIX}/*", timeout=1.0)
        return {str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok is not None}

    def wait_for(self, names: list[str], timeout: float, setting: str = "") -> None:
        """Block until every named node announced itself (its subscriptions are declared
        before its token, so it will receive what is published from now on). After `timeout` s
        a TimeoutError names the missing nodes, the `setting` that gave the time-out (the
        caller's option) and SLOW_START_HINT."""
        deadline = time.monotonic() + timeout
        while True:
            missing = set(names) - self.alive_nodes()
            if not missing:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"node(s) {', '.join(sorted(missing))} did not come up within {timeout:.0f} s"
                    f"{f' ({setting})' if setting else ''}: {SLOW_START_HINT}"
                )
            time.sleep(0.02)

    def wait_gone(self, names: list[str], timeout: float) -> bool:
        """Block until none of the named nodes is alive (False after `timeout`). A producer
        calls this before closing: closing a session drops what its queue still holds, which
        is a lot when a reliable subscriber is behind."""
        deadline = time.monotonic() + timeout
        while set(names) & self.alive_nodes():
            if time.monotonic() > deadline:
                return False
            self.maybe_publish_health()
            time.sleep(0.05)
        return True

    # -- health ----------------------------------------------------------------------------
    def health_message(self, state: str = "running") -> codecs.Health:
        """The health message; the final one ("stopping") also carries the trace summary."""
        extra = dict(self.extra)
        if self.trace is not None and state == "stopping":
            extra.update(self.trace.summary())
        return codecs.Health(
            header=self.header(codecs.Health, RUN_STREAM, -1),
            node=self.name,
            pid=os.getpid(),
            restarts=self.restarts,
            uptime_s=time.monotonic() - self.started,
            state=state,
            received=dict(self.received),
            published=dict(self.published),
            rejected=dict(self.rejected),
            gaps=dict(self.gaps),
            publisher_resets=dict(self.publisher_resets),
            extra=extra,
        )

    def maybe_publish_health(self) -> None:
        now = time.monotonic()
        if now >= self._next_health:
            self._next_health = now + HEALTH_PERIOD_S
            self._health.put(self.health_message())

    def flush(self, timeout: float = 30.0) -> None:
        """Return once the hub has taken everything this session published so far: a query goes
        out behind the data on the same link, and the hub answers it only after routing that
        data. Closing a session without this drops what its queue still holds."""
        for _ in self.session.get(f"{FLUSH_PREFIX}/{self.name}", timeout=timeout):
            pass

    def close(self) -> None:
        """Stop handling messages, publish the final health message, flush, and leave the bus (a
        subscription blocked on the full inbox gives up, so the session's close never waits for a
        reader that is gone)."""
        self._closing = True
        self.handle_on_arrival(None)
        self._health.put(self.health_message("stopping"))
        self._rejections.flush()
        if self._cache_queryable is not None:
            self._cache_queryable.close()
        self.flush()
        if self._token is not None:
            self._token.undeclare()
        for sub in self._subscribers:
            sub.undeclare()
        self.session.close()


def _sequence_number(payload: bytes) -> int | None:
    """header.seq of a payload (None if unreadable): how recovery tells cached from live copies."""
    try:
        seq = codecs.unpack(payload).get("header", {}).get("seq")
    except (codecs.MessageError, AttributeError):
        return None
    return seq if isinstance(seq, int) else None


def setup_node_logging() -> None:
    """Node logs: one line per event on stdout (the launcher prefixes them with the node name)."""
    logging.basicConfig(
        stream=sys.stdout, level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", force=True
    )


class NodeLogic:
    """What a node does, in the steps `run_node` drives: `subscribe` (everything before the
    node's liveliness token: subscriptions, queryables, warm-up), then, until `done()`, `handle`
    each message received and `tick` after every wait, and `finish` once done. A producer (the
    replay) does its work in `tick`."""

    receive_timeout: float = 1.0  # s `run_node` waits for a message before ticking
    # handle (and tick after) each message on zenoh's thread as it arrives (BusNode.handle_on_arrival),
    # the node's own thread ticking only on time-outs, under the same lock: for a node whose
    # latency counts and whose handle is short (it holds up the link from the hub meanwhile)
    handle_on_arrival: bool = False
    # seconds the loop sleeps after it handled the last message of the inbox, so that what arrives
    # meanwhile is handled in one burst (fewer wake-ups, caches still warm): for a node whose
    # latency does not matter. Flat out the evaluator's CPU per frame fell (six
    # alternating pairs of runs: 2-35%), at 10 Hz it adds this much to when a message is handled.
    coalesce_s: float = 0.0

    def subscribe(self) -> None:
        pass

    def handle(self, received: Received) -> None:
        pass

    def tick(self) -> None:
        pass

    def done(self) -> bool:
        raise NotImplementedError

    def finish(self) -> None:
        pass


def freeze_heap() -> None:
    """Collect once, then move every object alive into the permanent generation (gc.freeze): a
    process's imports and start-up state never need collecting, and a full collection over them
    (5-14 ms in the launcher's process) holds the interpreter while a message's callback waits
    (in the pipeline at 10 Hz, tracks reached the launcher's collector 5.1 ms late that way).
    Later collections only look at what was allocated after this."""
    gc.collect()
    gc.freeze()


def run_node(node: BusNode, logic: NodeLogic) -> int:
    """The one loop of every node: subscribe, announce, receive / handle / tick until done,
    finish, and leave the bus (final health, flush, close) whatever happened. With
    `logic.handle_on_arrival`, zenoh's thread handles (and ticks after) each message as it arrives
    and this loop only ticks on time-outs; `node.handling` keeps the two apart."""
    try:
        if logic.handle_on_arrival:
            node.handle_on_arrival(lambda received: _handle_and_tick(node, logic, received))
        logic.subscribe()
        freeze_heap()  # after the node's start-up and warm-up, before its first message
        raise_signalled()
        node.announce()
        while not logic.done():
            raise_signalled()
            received = node.receive(timeout=logic.receive_timeout)
            with node.handling:
                if received is not None:
                    logic.handle(received)
                logic.tick()
            if received is not None and logic.coalesce_s and node.inbox.empty():
                time.sleep(logic.coalesce_s)
        node.handle_on_arrival(None)
        logic.finish()
    finally:
        node.close()
    return 0


def _handle_and_tick(node: BusNode, logic: NodeLogic, received: Received) -> None:
    logic.handle(received)
    logic.tick()
    if logic.done():
        node.wake()


def node_main(prog: str, doc: str, config_cls: type, run, argv: list[str] | None) -> int:
    """Entry point of a node process: SIGTERM and SIGINT handling, logging, its options from its
    config dataclass (pipeline/config.py), and `run(config)`; bad input is one error line and exit
    code 2, a wait that timed out one error line and exit code 1. The signal handlers come first and
    the argument parsing is inside the `try`: a launch stopped while this node parsed its options
    (argparse's first gettext lookups, a few ms on a loaded machine) printed a traceback, not the
    "interrupted" line."""
    from pipeline.errors import InputError

    signal.signal(signal.SIGTERM, _stop_requested)
    signal.signal(signal.SIGINT, _interrupt_requested)
    setup_node_logging()
    try:
        config = _node_config(prog, doc, config_cls, argv)
        _watch_launcher()
        return int(run(config) or 0)
    except InputError as exc:
        log.error("%s: error: %s", prog, exc)
        return 2
    except TimeoutError as exc:  # a wait that gave up (BusNode.wait_for): what it waited for says it all
        log.error("%s: error: %s", prog, exc)
        return 1
    except StopRequested:
        log.info("stopped (SIGTERM)")
        return 0
    except KeyboardInterrupt:
        log.info("interrupted (SIGINT)")
        return 130


def _node_config(prog: str, doc: str, config_cls: type, argv: list[str] | None):
    """The node's config from its command line; a bad value is argparse's usage error (exit code 2)."""
    import argparse

    parser = argparse.ArgumentParser(prog=prog, description=doc.strip().splitlines()[0])
    add_arguments(parser, config_cls)
    try:
        return from_namespace(config_cls, parser.parse_args(argv))
    except ValueError as exc:  # a config's own check of its values
        parser.error(str(exc))


class StopRequested(Exception):
    """SIGTERM: leave the bus cleanly (the node's `finally` closes its session) and exit 0."""


class _Signalled:
    """That a signal came, for its handler, which takes no lock: a second signal is handled inside
    the first one's handler, and one that came while a threading.Event's lock was held there
    (Event.set) waited for it for ever (a tracker hung that way after its launcher was killed:
    SIGTERM from the kernel and from its launcher watch). `first()` is one C call, which no
    handler interrupts."""

    def __init__(self) -> None:
        self._count = itertools.count()
        self.came = False

    def first(self) -> bool:
        """Note one more signal; True for the first."""
        self.came = True
        return next(self._count) == 0


_stop_signalled = _Signalled()


def _stop_requested(signum, frame) -> None:
    """SIGTERM: raise StopRequested in the main thread, once (a second signal must not break the
    clean-up the first one started), with a hard exit as the backstop."""
    if not _stop_signalled.first():
        return
    exit_after(STOP_GRACE_S, 143)
    raise StopRequested()


_interrupt_signalled = _Signalled()


def _interrupt_requested(signum, frame) -> None:
    """SIGINT: raise KeyboardInterrupt in the main thread, as Python's own handler does, and remember it."""
    _interrupt_signalled.first()
    raise KeyboardInterrupt


def raise_signalled() -> None:
    """Raise again the KeyboardInterrupt or StopRequested of a signal whose exception was swallowed
    where it was raised: inside a C callback (llvmlite's, while numba compiles on a cold cache)
    Python reports it as "Exception ignored" and goes on, and the node never stopped."""
    if _interrupt_signalled.came:
        raise KeyboardInterrupt
    if _stop_signalled.came:
        raise StopRequested()


def exit_after(seconds: float, code: int) -> None:
    """A backstop: end the process hard after `seconds`, whatever the main thread is stuck in."""

    def hard_exit() -> None:
        log.error("still running %.0f s after stopping: exiting", seconds)
        sys.stdout.flush()
        os._exit(code)

    timer = threading.Timer(seconds, hard_exit)
    timer.daemon = True
    timer.start()


def _watch_launcher() -> None:
    """Under the launcher (MOT3D_LAUNCHER_PID set): stop when it is gone. The kernel sends SIGTERM
    when it dies (PR_SET_PDEATHSIG, pipeline/launcher.py); this thread also sees it when that
    signal was lost (the launcher's thread that started us ended, a PID namespace) by polling
    the parent pid, and then stops the node the same way."""
    launcher = os.environ.get(LAUNCHER_PID_ENV)
    if not launcher or not launcher.isdigit():
        return

    def watch() -> None:
        while os.getppid() == int(launcher):
            time.sleep(0.5)
        log.warning("launcher (pid %s) gone: stopping", launcher)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="launcher-watch", daemon=True).start()
