"""Writes bus payloads to an MCAP recording (see pipeline/mcap_io.py for the layout). No zenoh here.

Crash safety: messages go into small chunks, and `flush` (called by the node every
`flush_interval_s`) closes the chunk in progress and hands it to the OS. A process killed with
SIGKILL therefore leaves every chunk flushed before the kill readable; only the footer and the
summary section are missing, which the linear reader in pipeline.mcap_io does not need.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.mcap_io import MESSAGE_ENCODING, SCHEMA_ENCODING, bundled_schema, has_schema, peek_header

COMPRESSIONS = ("none", "lz4", "zstd")


@dataclass
class WriterConfig:
    chunk_size: int = 256 * 1024  # bytes of messages per chunk before it is closed
    compression: str = "none"  # "none", "lz4" or "zstd"; point clouds barely compress, so none is the fast default


class RecordingWriter:
    def __init__(self, path: str | Path, config: WriterConfig = WriterConfig()):
        from mcap.writer import CompressionType, Writer

        if config.compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, not {config.compression!r}")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, "wb")
        compression = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}[
            config.compression
        ]
        self._writer = Writer(self._file, chunk_size=config.chunk_size, compression=compression)
        self._writer.start(profile="mot3d", library="mot3d recorder")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self.messages = 0
        self.bytes = 0
        self.unreadable_headers = 0

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None) -> dict | None:
        """Append one payload received on `key`; returns its header (None if unreadable, in
        which case it is still recorded, on a channel without schema)."""
        log_time = time.time_ns() if log_time_ns is None else log_time_ns
        header = peek_header(payload)
        schema_name = header.get("schema") if header is not None else None
        if not has_schema(schema_name):
            self.unreadable_headers += 1
            header, schema_name = None, ""
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            channel_id = self._channel_ids[key] = self._register_channel(key, schema_name)
        stamp, seq = (header.get("stamp_ns"), header.get("seq")) if header is not None else (log_time, 0)
        self._writer.add_message(
            channel_id,
            log_time=log_time,
            data=payload,
            publish_time=stamp if _is_uint(stamp, 64) else log_time,
            sequence=seq if _is_uint(seq, 32) else 0,
        )
        self.messages += 1
        self.bytes += len(payload)
        return header

    def _register_channel(self, key: str, schema_name: str) -> int:
        schema_id = 0
        if schema_name:
            schema_id = self._schema_ids.get(schema_name)
            if schema_id is None:
                schema_id = self._schema_ids[schema_name] = self._writer.register_schema(
                    schema_name, SCHEMA_ENCODING, bundled_schema(schema_name)
                )
        return self._writer.register_channel(key, MESSAGE_ENCODING, schema_id)

    def flush(self) -> None:
        """Close the chunk in progress and pass everything to the OS."""
        self._writer.flush()

    def close(self) -> None:
        """Write the summary section and footer, and close the file. Once only; when the disk is
        full the footer cannot be written, the file is closed all the same and the OSError raised
        (the file stays readable up to its last complete chunk)."""
        if self._file.closed:
            return
        try:
            self._writer.finish()
        finally:
            try:
                self._file.close()
            except OSError:
                pass  # the buffered rest cannot be written either: finish() already raised why


def _is_uint(value, bits: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**bits
