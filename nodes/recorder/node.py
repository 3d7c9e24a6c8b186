"""recorder: writes every message on the bus to an MCAP file (pipeline/mcap_io.py describes it).

Subscribes to the key expressions of --keys (default: mot/** plus the health and metrics keys,
which `**` does not match because their `@` chunks are verbatim) and records the raw payloads
as received, with their receive time (payloads over --max-payload bytes are counted as rejected,
not recorded). Delivery is reliable and blocking: while a subscription's
channel is full, zenoh waits, so a slow disk slows the reliable publishers instead of losing
messages. The chunk in progress is flushed every --flush-interval seconds, so a
killed recorder leaves a file readable up to its last flush. SIGTERM or SIGINT stops it, and so
does --until-gone: once the named nodes were all seen on the bus and then all stayed away for
--linger seconds (a launcher restarting one of them does not end the recording). Stopping, it
stops listening, writes what is still in the inbox and finishes the file.

A write that fails (a full disk: ENOSPC) ends the recording: the recorder logs why, counts it in
its health extra (`disk_full`, or `write_errors`), stops listening (what is still queued is
dropped, so no publisher waits on it), closes the file (readable up to its last complete chunk),
leaves the bus and exits with code 1.

With --foxglove FILE it also writes a Foxglove-native copy (the channels of the live viewer,
pipeline/foxglove_scene.py): once the recording is finished and the recorder has left the bus, it
converts the finished file, as `mot3d record --export-foxglove` does. Converting while recording
would share this process (and the GIL) with the lossless writer, whose pace is the pace of every
reliable publisher. (A conversion thread beside the writer, tried: the replay flat out with point
clouds went 46 and 51 frames/s with it, 66 and 46 without, on 2 shared cores: lost in this host's
noise, but never free.) The run's end waits for the conversion: about 1 s per 60 frames with clouds.
"""

from __future__ import annotations

import errno
import logging
import signal
import time

from nodes.recorder.mcap_writer import RecordingWriter, WriterConfig
from nodes.recorder.settings import RecorderConfig
from pipeline import bus, guards
from pipeline.foxglove_scene import export_recording
from pipeline.liveliness import UntilGone

log = logging.getLogger("mot3d.recorder")


class Recorder(bus.NodeLogic):
    """Subscribes before the node's liveliness token exists, so a node that waits for the
    recorder's token knows it is listening.

    Each subscription delivers into a bounded zenoh FIFO channel that the writer loop (`tick`)
    drains; a full channel holds up zenoh's delivery (back-pressure) without blocking a Python
    callback. The node's own inbox is unused, so `run_node` does not wait on it."""

    POLL_S = 0.0005  # sleep between polls of empty channels
    receive_timeout = 0.0

    def __init__(self, config: RecorderConfig, node: bus.BusNode):
        self.config = config
        self.node = node
        self.session = node.session
        self.stop_requested = False
        self.all_gone: UntilGone | None = None
        self.next_flush = 0.0
        self.writer = RecordingWriter(config.out, WriterConfig(config.chunk_size, config.compression))
        self._subscribers = []
        self._channels = []  # the subscribers' handlers: read here while a thread may undeclare the subscribers
        self._next = 0  # channel to read first (round robin, so no subscription starves the others)
        self._last_seq: dict[tuple, int] = {}  # (key, publisher session) -> last sequence number
        self.failure: str | None = None  # why writing failed, once it did

    def fail(self, exc: OSError) -> None:
        """Writing failed: stop recording (what arrives from now on is dropped)."""
        if self.failure is not None:
            return
        self.failure = f"{exc.strerror or exc} writing {self.config.out}"
        self.node.count("disk_full" if exc.errno == errno.ENOSPC else "write_errors")
        log.error("recording stopped: %s; closing what was written", self.failure)
        self.stop_requested = True

    def subscribe(self) -> None:
        import zenoh

        for key_expr in [k.strip() for k in self.config.keys.split(",") if k.strip()]:
            subscriber = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(self.config.inbox_size))
            self._subscribers.append(subscriber)
            self._channels.append(subscriber.handler)
        self.all_gone = UntilGone(self.session, [n for n in self.config.until_gone.split(",") if n], self.config.linger)
        self.next_flush = time.monotonic() + self.config.flush_interval
        log.info("recording %s to %s", self.config.keys, self.config.out)

    def done(self) -> bool:
        return self.stop_requested or self.all_gone()

    def tick(self) -> None:
        self.write_one(timeout=self.config.flush_interval)
        if time.monotonic() >= self.next_flush and self.failure is None:
            try:
                self.writer.flush()
            except OSError as exc:
                self.fail(exc)
            self.next_flush = time.monotonic() + self.config.flush_interval
        self.node.extra.update(
            recorded_messages=self.writer.messages,
            recorded_bytes=self.writer.bytes,
            unreadable_headers=self.writer.unreadable_headers,
        )

    def finish(self) -> None:
        """Stop listening, write what is queued, finish the file (before the final health message,
        so that it says whether the file could be finished)."""
        self.all_gone.close()
        self.stop()
        self.close_file()

    def close_file(self) -> None:
        try:
            self.writer.close()
        except OSError as exc:
            self.fail(exc)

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
            except zenoh.ZError:  # empty and closed: its subscriber was undeclared; the others may still hold samples
                self._channels.remove(channel)
                return self.next_sample()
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
        if self.failure is not None:
            self.node.count("dropped_after_failure")
            return True
        key = str(sample.key_expr)
        size = len(sample.payload)
        if size > self.config.max_payload:
            self.node.reject("too_large", f"not recorded: a payload of {size} bytes on {key} (--max-payload)")
            return True
        try:
            header = self.writer.write(key, sample.payload.to_bytes(), time.time_ns())
        except OSError as exc:
            self.fail(exc)
            return True
        if header is not None:
            schema = header["schema"]
            self.node.received[schema] = self.node.received.get(schema, 0) + 1
            problem = guards.key_disagreement(key, header.get("stream"), header.get("source"))
            if problem:  # recorded as it came, but its numbers are not a publisher's
                self.node.reject("key_mismatch", f"recorded, not counted: {key}: {problem}")
            else:
                self._count_sequence(key, guards.sample_session(sample), header.get("seq"))
        return True

    def _count_sequence(self, key: str, session, seq) -> None:
        """Gaps and resets per publisher session on a key (as pipeline/bus.py counts them)."""
        if not isinstance(seq, int):
            return
        last = self._last_seq.get((key, session), -1)
        if seq > last + 1:
            self.node.gaps[key] = self.node.gaps.get(key, 0) + seq - last - 1
        elif seq <= last:
            self.node.publisher_resets[key] = self.node.publisher_resets.get(key, 0) + 1
        self._last_seq[(key, session)] = seq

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


def run(config: RecorderConfig) -> int:
    node = bus.BusNode(config.name, config.endpoint, announce=False)
    try:
        recorder = Recorder(config, node)
    except OSError as exc:
        log.error("cannot write the recording %s: %s", config.out, exc.strerror or exc)
        node.count("disk_full" if exc.errno == errno.ENOSPC else "write_errors")
        node.close()
        return 1

    def stop(signum, frame) -> None:  # stop listening, write what is queued, finish the file ...
        recorder.stop_requested = True
        bus.exit_after(bus.STOP_GRACE_S, 128 + signum)  # ... or end hard if that does not happen

    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, stop)
    try:
        bus.run_node(node, recorder)
    finally:
        recorder.close_file()
    if recorder.failure is not None:
        log.error("recording incomplete: %s", recorder.failure)
        return 1
    log.info("recorded %d messages (%.1f MB) to %s", recorder.writer.messages, recorder.writer.bytes / 1e6, config.out)
    if config.foxglove:
        export = export_recording(config.out, config.foxglove)
        log.info("Foxglove copy: %s", export.describe())
    return 0


def main(argv: list[str] | None = None) -> int:
    return bus.node_main("recorder", __doc__, RecorderConfig, run, argv)
