"""`mot3d replay FILE`: publish a recording again, payloads byte for byte as recorded.

Messages go out in recorded order on their recorded keys (or --remap'ped ones), with their
original relative timing (receive times at the recorder) divided by --rate, or with
`--rate max` as fast as the reliable subscribers take them (RELIABLE + BLOCK, nothing
dropped). --keys selects what is replayed: the default `mot/**` leaves out the health and
metrics keys (their `@` chunks are verbatim, so `**` does not match them), which belong to the
run that was recorded. The payloads keep their recorded sequence numbers, so subscribers see a
replayed publisher exactly as the original one.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass, field

DEFAULT_KEYS = "mot/**"
log = logging.getLogger("mot3d.replay")


@dataclass
class RecordingReplayConfig:
    path: str
    keys: str = DEFAULT_KEYS  # comma-separated key expressions to replay
    rate: float | None = 1.0  # speed factor; None = as fast as possible
    remap: list[tuple[str, str]] = field(default_factory=list)  # (old key prefix, new key prefix)
    wait_for: str = ""  # comma-separated node names to wait for before the first message
    wait_timeout: float = 60.0
    linger_for: str = ""  # comma-separated node names to stay on the bus for until they have left it
    name: str = "replay"
    endpoint: str = ""


def parse_rate(text: str) -> float | None:
    if text == "max":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"rate must be a positive number or 'max', not {text!r}") from None
    if not rate > 0:
        raise argparse.ArgumentTypeError(f"rate must be a positive number or 'max', not {text!r}")
    return rate


def parse_remap(text: str) -> tuple[str, str]:
    old, sep, new = text.partition("=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"remap must be OLD=NEW (key prefixes), not {text!r}")
    return old.rstrip("/"), new.rstrip("/")


def remapped(key: str, remap: list[tuple[str, str]]) -> str:
    """The first rule whose OLD is the key or a whole-chunk prefix of it rewrites that prefix."""
    for old, new in remap:
        if key == old or key.startswith(old + "/"):
            return new + key[len(old) :]
    return key


class KeyFilter:
    def __init__(self, exprs: str):
        import zenoh

        self._exprs = [zenoh.KeyExpr(e.strip()) for e in exprs.split(",") if e.strip()]
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            import zenoh

            hit = self._cache[key] = any(e.includes(zenoh.KeyExpr(key)) for e in self._exprs)
        return hit


class RawPublishers:
    """Reliable, blocking publishers of already-encoded payloads, one per key. (bus.Publisher
    stamps fresh sequence numbers; a replay must keep the recorded ones.)"""

    def __init__(self, session):
        self.session = session
        self._publishers: dict = {}

    def put(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            import zenoh

            publisher = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        publisher.put(payload)

    def undeclare(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()


def replay(config: RecordingReplayConfig) -> tuple[int, int]:
    """Publish the recording; returns (messages, bytes) published."""
    from pipeline import bus
    from pipeline.mcap_io import Recording

    recording = Recording(config.path)
    node = bus.BusNode(config.name, config.endpoint or bus.DEFAULT_ENDPOINT)  # first: the bus configures zenoh
    selected = KeyFilter(config.keys)
    publishers = RawPublishers(node.session)
    messages = size = 0
    try:
        wait_for = [n for n in config.wait_for.split(",") if n]
        if wait_for:
            node.wait_for(wait_for, config.wait_timeout, setting="--wait-timeout")
        start_wall = first_log = None
        for m in recording.messages():
            if not selected(m.topic):
                continue
            if config.rate is not None:
                if first_log is None:
                    start_wall, first_log = time.monotonic(), m.log_time
                delay = start_wall + (m.log_time - first_log) / 1e9 / config.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            publishers.put(remapped(m.topic, config.remap), m.data)
            messages += 1
            size += len(m.data)
            node.maybe_publish_health()
        linger_for = [n for n in config.linger_for.split(",") if n]
        if linger_for:
            wait_gone(node, linger_for, config.wait_timeout)
        if recording.truncated:
            log.warning(
                "%s ends early (a recorder that did not finish): replayed up to its last complete chunk", config.path
            )
    finally:
        node.extra.update(replayed_messages=messages, replayed_bytes=size)
        publishers.undeclare()
        node.close()
    return messages, size


def wait_gone(node, names: list[str], timeout: float) -> None:
    """Stay until the named nodes' liveliness tokens are gone. A session that closes while its
    last messages still wait behind a slow reliable subscriber loses them, so a replay whose
    consumers end at end of stream stays until they have ended."""
    deadline = time.monotonic() + timeout
    while set(names) & node.alive_nodes():
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"node(s) {', '.join(sorted(set(names) & node.alive_nodes()))} still running after {timeout:.0f} s"
            )
        node.maybe_publish_health()
        time.sleep(0.05)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "replay", help="publish an MCAP recording again (original timing, scaled, or as fast as possible)"
    )
    p.add_argument("file", help="recording (.mcap) written by the recorder node")
    p.add_argument(
        "--keys", default=DEFAULT_KEYS, help=f"comma-separated key expressions to replay (default: {DEFAULT_KEYS})"
    )
    p.add_argument(
        "--rate", type=parse_rate, default=1.0, help="speed factor of the original timing, or max (default: 1.0)"
    )
    p.add_argument(
        "--remap",
        type=parse_remap,
        action="append",
        default=[],
        metavar="OLD=NEW",
        help="publish keys under prefix OLD under prefix NEW instead (repeatable)",
    )
    p.add_argument("--wait-for", default="", help="comma-separated node names to wait for before the first message")
    p.add_argument("--wait-timeout", type=float, default=60.0, help="seconds (default: 60)")
    p.add_argument(
        "--linger-for",
        default="",
        metavar="NODES",
        help="comma-separated node names to stay on the bus for, after the last message, until they have left it",
    )
    p.add_argument("--name", default="replay", help="node name on the bus (default: replay)")
    p.add_argument("--endpoint", default="", help="hub endpoint (default: tcp/127.0.0.1:7447)")
    p.set_defaults(func=run)


def run(args) -> int:
    config = RecordingReplayConfig(
        args.file,
        args.keys,
        args.rate,
        args.remap,
        args.wait_for,
        args.wait_timeout,
        args.linger_for,
        args.name,
        args.endpoint,
    )
    start = time.monotonic()
    try:
        messages, size = replay(config)
    except TimeoutError as exc:
        print(f"mot3d replay: error: {exc}", file=sys.stderr)
        return 1
    seconds = time.monotonic() - start
    print(f"replayed {messages} messages ({size / 1e6:.2f} MB) from {args.file} in {seconds:.2f} s")
    return 0
