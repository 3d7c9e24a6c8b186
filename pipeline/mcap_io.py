"""mot3d recordings: MCAP files with one channel per key, msgpack messages, JSON Schema schemas.

A recording holds the payloads exactly as they went over the bus. Each channel's schema is the
message type's JSON Schema with the common definitions embedded (so it is self-contained);
each message keeps its receive time (MCAP log_time), the header's stamp_ns (publish_time) and
the header's per-publisher sequence number (sequence). Reading is linear and tolerates a file
that ends early (a recorder that was killed): everything up to the last complete chunk is read.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import msgpack

from pipeline.codecs import SCHEMA_DIR, schema_file
from pipeline.errors import InputError

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
COMMON_SCHEMA = "common.schema.json"


@cache
def bundled_schema(schema_name: str) -> bytes:
    """The JSON Schema of message type `schema_name` (e.g. mot3d.detections) with the common
    definitions embedded under $defs as a resource with their own $id, so the `$ref`s to
    urn:mot3d:schemas:common resolve without the schemas/ folder."""
    schema = json.loads(schema_file(schema_name).read_text())
    common = json.loads((SCHEMA_DIR / COMMON_SCHEMA).read_text())
    schema.setdefault("$defs", {})["mot3d_common"] = common
    return json.dumps(schema, sort_keys=True).encode()


def has_schema(schema_name) -> bool:
    """Whether schemas/ defines the message type (the codecs' types, and e.g. mot3d.source_switch)."""
    return isinstance(schema_name, str) and schema_name.startswith("mot3d.") and schema_file(schema_name).is_file()


def peek_header(payload: bytes) -> dict | None:
    """The header map of a msgpack message without decoding its arrays; None when the payload
    is not a msgpack map with a header map."""
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(payload), 1))
    try:
        unpacker.feed(payload)  # a payload over msgpack's default buffer (100 MiB) would raise here
        for _ in range(unpacker.read_map_header()):
            if unpacker.unpack() == "header":
                header = unpacker.unpack()
                return header if isinstance(header, dict) else None
            unpacker.skip()
    except Exception:  # msgpack raises several unrelated exception types on bad input
        return None
    return None


@dataclass
class RecordedMessage:
    topic: str
    schema_name: str  # "" when the channel has no schema (a payload without a readable header)
    log_time: int  # ns, when the recorder received it
    publish_time: int  # ns, header.stamp_ns
    sequence: int  # header.seq
    data: bytes


class Recording:
    """Reads a recording in file order. After `messages()` is exhausted, `truncated` says
    whether the file ended before its footer (the writer did not finish)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.truncated = False
        if not self.path.is_file():
            raise InputError("recording not found", str(self.path))

    def messages(self) -> Iterator[RecordedMessage]:
        from mcap.exceptions import EndOfFile, InvalidMagic, McapError
        from mcap.records import Channel, Footer, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        self.truncated = True
        started = footer = False
        with open(self.path, "rb") as stream:
            records = StreamReader(stream).records
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    self.truncated = not footer
                    return
                except InvalidMagic as exc:
                    if not started:
                        raise InputError(f"not an MCAP file ({exc})", str(self.path)) from None
                    return
                except (EndOfFile, struct.error, McapError, ValueError):
                    # the file ends inside a record (or a chunk whose bytes are incomplete)
                    if not started:
                        size = self.path.stat().st_size
                        raise InputError(
                            f"not an MCAP recording: it ends before its first record ({size} bytes)", str(self.path)
                        ) from None
                    return
                started = True
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Message):
                    topic, schema_name = channels[record.channel_id]
                    yield RecordedMessage(
                        topic, schema_name, record.log_time, record.publish_time, record.sequence, record.data
                    )
                elif isinstance(record, Footer):
                    footer = True


@dataclass
class PublisherSummary:
    """The sequence numbers one publisher (a key and the header's source) stamped."""

    messages: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    missing: int = 0  # sequence numbers skipped between received ones
    duplicates: int = 0
    resets: int = 0  # times the sequence number went back below the last one (publisher restarted)

    def add(self, seq: int) -> None:
        self.messages += 1
        if self.last_seq is None:
            self.first_seq = seq
        elif seq == self.last_seq:
            self.duplicates += 1
        elif seq > self.last_seq + 1:
            self.missing += seq - self.last_seq - 1
        elif seq < self.last_seq:
            self.resets += 1
        self.last_seq = seq

    @property
    def complete(self) -> bool:
        return self.first_seq == 0 and self.missing == 0 and self.duplicates == 0 and self.resets == 0


@dataclass
class ChannelSummary:
    topic: str
    schema_name: str
    messages: int = 0
    bytes: int = 0


@dataclass
class RecordingSummary:
    path: str
    truncated: bool = False
    messages: int = 0
    bytes: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    channels: dict[str, ChannelSummary] = field(default_factory=dict)
    publishers: dict[tuple[str, str], PublisherSummary] = field(default_factory=dict)
    unreadable_headers: int = 0

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9

    def to_json(self) -> dict:
        return {
            "path": self.path,
            "truncated": self.truncated,
            "messages": self.messages,
            "bytes": self.bytes,
            "duration_s": self.duration_s,
            "unreadable_headers": self.unreadable_headers,
            "channels": {
                t: {"schema": c.schema_name, "messages": c.messages, "bytes": c.bytes} for t, c in self.channels.items()
            },
            "publishers": [
                {"topic": t, "source": s, **vars(p), "complete": p.complete} for (t, s), p in self.publishers.items()
            ],
        }


def summarize(path: str | Path) -> RecordingSummary:
    recording = Recording(path)
    summary = RecordingSummary(str(path))
    for m in recording.messages():
        summary.messages += 1
        summary.bytes += len(m.data)
        summary.start_ns = m.log_time if summary.start_ns is None else min(summary.start_ns, m.log_time)
        summary.end_ns = m.log_time if summary.end_ns is None else max(summary.end_ns, m.log_time)
        channel = summary.channels.get(m.topic) or summary.channels.setdefault(
            m.topic, ChannelSummary(m.topic, m.schema_name)
        )
        channel.messages += 1
        channel.bytes += len(m.data)
        header = peek_header(m.data)
        if header is None or not isinstance(header.get("source"), str):
            summary.unreadable_headers += 1
            continue
        key = (m.topic, header["source"])
        publisher = summary.publishers.get(key) or summary.publishers.setdefault(key, PublisherSummary())
        publisher.add(m.sequence)
    summary.truncated = recording.truncated
    return summary
