"""recorder: writes every message on the bus to an MCAP file (pipeline/mcap_io.py describes it).

Subscribes to the key expressions of --keys (default: mot/** plus the health and metrics keys,
which `**` does not match because their `@` chunks are verbatim) and records the raw payloads
as received, with their receive time. Delivery is reliable and blocking: while a subscription's
channel is full, zenoh waits, so a slow disk slows the reliable publishers instead of losing
messages. The chunk in progress is flushed every --flush-interval seconds, so a
killed recorder leaves a file readable up to its last flush. SIGTERM or SIGINT stops it, and so
does --until-gone: once the named nodes were all seen on the bus and then all stayed away for
--linger seconds (a launcher restarting one of them does not end the recording). Stopping, it
stops listening, writes what is still in the inbox and finishes the file.
"""

from __future__ import annotations

import argparse
import logging
import signal
import time
from dataclasses import dataclass

from nodes.recorder.mcap_writer import COMPRESSIONS, RecordingWriter, WriterConfig
from pipeline import bus

log = logging.getLogger("mot3d.recorder")
DEFAULT_KEYS = f"mot/**,{bus.HEALTH_PREFIX}/**,{bus.METRICS_PREFIX}/**"


@dataclass
class RecorderConfig:
    out: str
    keys: str = DEFAULT_KEYS  # comma-separated key expressions
    chunk_size: int = WriterConfig.chunk_size
    compression: str = WriterConfig.compression
    flush_interval: float = 0.1  # seconds between flushes of the chunk in progress
    inbox_size: int = 128  # messages per subscription waiting to be written before delivery blocks
    until_gone: str = ""  # comma-separated node names: stop once all of them have left the bus
    linger: float = 1.0  # seconds all of --until-gone must stay away before the recorder stops
    name: str = "recorder"
    endpoint: str = bus.DEFAULT_ENDPOINT


class Recorder:
    """Subscribes on `session` before the node's liveliness token exists, so a node that waits
    for the recorder's token knows it is listening.

    Each subscription delivers into a bounded zenoh FIFO channel that the writer loop drains;
    a full channel holds up zenoh's delivery (back-pressure) without blocking a Python callback."""

    POLL_S = 0.0005  # sleep between polls of empty channels

    def __init__(self, config: RecorderConfig, session):
        self.config = config
        self.session = session
        self.node: bus.BusNode | None = None
        self.writer = RecordingWriter(config.out, WriterConfig(config.chunk_size, config.compression))
        self._subscribers = []
        self._channels = []  # the subscribers' handlers: read here while a thread may undeclare the subscribers
        self._next = 0  # channel to read first (round robin, so no subscription starves the others)
        self._last_seq: dict[str, int] = {}

    def subscribe(self) -> None:
        import zenoh

        for key_expr in [k.strip() for k in self.config.keys.split(",") if k.strip()]:
            subscriber = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(self.config.inbox_size))
            self._subscribers.append(subscriber)
            self._channels.append(subscriber.handler)

    def unsubscribe(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
        self._subscribers.clear()

    def next_sample(self):
        import zenoh

        for i in range(len(self._channels)):
            channel = self._channels[(self._next + i) % len(self._channels)]
            try:
                sample = channel.try_recv()
            except zenoh.ZError:  # empty and closed: its subscriber was undeclared
                self._channels.remove(channel)
                return None
            if sample is not None:
                self._next = (self._next + i + 1) % len(self._channels)
                return sample
        return None

    def write_one(self, timeout: float) -> bool:
        """Write the next message (log time: when it is taken from its channel); False if none
        arrived within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while (sample := self.next_sample()) is None:
            if time.monotonic() >= deadline or not self._channels:
                return False
            time.sleep(self.POLL_S)
        key = str(sample.key_expr)
        header = self.writer.write(key, sample.payload.to_bytes(), time.time_ns())
        if header is not None:
            schema = header["schema"]
            self.node.received[schema] = self.node.received.get(schema, 0) + 1
            self._count_sequence(key, header.get("seq"))
        return True

    def _count_sequence(self, key: str, seq) -> None:
        if not isinstance(seq, int):
            return
        last = self._last_seq.get(key, -1)
        if seq > last + 1:
            self.node.gaps[key] = self.node.gaps.get(key, 0) + seq - last - 1
        elif seq <= last:
            self.node.publisher_resets[key] = self.node.publisher_resets.get(key, 0) + 1
        self._last_seq[key] = seq

    def stop(self) -> None:
        """Stop listening and write what is still queued. The undeclaration runs in a thread
        because zenoh may be blocked on a full channel, which only frees once we read from it."""
        import threading

        undeclaring = threading.Thread(target=self.unsubscribe)
        undeclaring.start()
        while undeclaring.is_alive():
            self.write_one(timeout=0.01)
        while self.write_one(timeout=0.0):
            pass

    def update_health(self) -> None:
        self.node.extra.update(
            recorded_messages=self.writer.messages,
            recorded_bytes=self.writer.bytes,
            unreadable_headers=self.writer.unreadable_headers,
        )
        self.node.maybe_publish_health()


class UntilGone:
    """Whether the watched nodes were all seen alive and have all been gone for `linger` s.
    Follows their liveliness tokens with a subscriber, so a node alive for a moment is seen too."""

    def __init__(self, session, names: list[str], linger: float):
        import threading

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


def run(config: RecorderConfig) -> int:
    stop = []
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.append(True))
    session = bus.open_client(config.endpoint)
    recorder = Recorder(config, session)
    recorder.subscribe()
    node = recorder.node = bus.BusNode(config.name, session=session)
    try:
        log.info("recording %s to %s", config.keys, config.out)
        next_flush = time.monotonic() + config.flush_interval
        all_gone = UntilGone(session, [n for n in config.until_gone.split(",") if n], config.linger)
        while not stop and not all_gone():
            recorder.write_one(timeout=config.flush_interval)
            if time.monotonic() >= next_flush:
                recorder.writer.flush()
                next_flush = time.monotonic() + config.flush_interval
            recorder.update_health()
        all_gone.close()
        recorder.stop()
    finally:
        recorder.writer.close()
        node.close()
    log.info("recorded %d messages (%.1f MB) to %s", recorder.writer.messages, recorder.writer.bytes / 1e6, config.out)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = RecorderConfig(out="")
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument("--keys", default=d.keys, help=f"comma-separated key expressions to record (default: {d.keys})")
    p.add_argument("--chunk-size", type=int, default=d.chunk_size, help=f"bytes per chunk (default: {d.chunk_size})")
    p.add_argument(
        "--compression",
        default=d.compression,
        choices=COMPRESSIONS,
        help=f"chunk compression (default: {d.compression})",
    )
    p.add_argument(
        "--flush-interval",
        type=float,
        default=d.flush_interval,
        help=f"seconds between flushes (default: {d.flush_interval})",
    )
    p.add_argument(
        "--inbox-size",
        type=int,
        default=d.inbox_size,
        help=f"messages buffered before delivery blocks (default: {d.inbox_size})",
    )
    p.add_argument(
        "--until-gone",
        default=d.until_gone,
        metavar="NODES",
        help="comma-separated node names: stop once they were all seen and then all left the bus",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=d.linger,
        help=f"seconds they must stay away before stopping (default: {d.linger})",
    )
    bus.add_node_arguments(p, d.name, d.endpoint)


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("recorder", __doc__, add_arguments, lambda args: run(RecorderConfig(**vars(args))), argv)
