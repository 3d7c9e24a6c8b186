"""The recorder node's settings: its command-line options and launch-file keys (pipeline/config.py)."""

from __future__ import annotations

from dataclasses import dataclass

from nodes.recorder.mcap_writer import COMPRESSIONS, WriterConfig
from pipeline import bus
from pipeline.config import NodeSettings, setting

DEFAULT_KEYS = f"mot/**,{bus.HEALTH_PREFIX}/**,{bus.METRICS_PREFIX}/**"


@dataclass(frozen=True, kw_only=True)
class RecorderConfig(NodeSettings):
    name: str = setting("recorder", "node name on the bus")
    out: str = setting(help="MCAP file to write")
    keys: str = setting(DEFAULT_KEYS, "comma-separated key expressions to record")
    chunk_size: int = setting(WriterConfig.chunk_size, "bytes per chunk")
    compression: str = setting(WriterConfig.compression, "chunk compression", choices=COMPRESSIONS)
    flush_interval: float = setting(0.1, "seconds between flushes of the chunk in progress")
    inbox_size: int = setting(128, "messages per subscription waiting to be written before delivery blocks")
    until_gone: str = setting(
        "", "comma-separated node names: stop once they were all seen and then all left the bus", node_list=True
    )
    linger: float = setting(1.0, "seconds all of --until-gone must stay away before the recorder stops")
    max_payload: int = setting(64 << 20, "bytes: larger payloads are not recorded (counted as rejected too_large)")
    foxglove: str = setting(
        "",
        "also write a Foxglove-native MCAP copy (the live viewer's channels) to this file, converted once the "
        "recording ends",
        metavar="FILE",
    )


CONFIG = RecorderConfig
