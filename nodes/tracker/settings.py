"""The tracker node's settings: its command-line options and launch-file keys (pipeline/config.py)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import NodeSettings, setting


@dataclass(frozen=True, kw_only=True)
class TrackerNodeConfig(NodeSettings):
    name: str = setting("tracker", "node name on the bus")
    detector: str = setting("pointrcnn", "detection source to track at the start (mot/*/detections/<source>)")
    categories: str = setting("Car,Pedestrian,Cyclist", "comma-separated categories to track")
    mode: str = setting("default", "tracker mode", choices=("default", "reference"))
    ego: str = setting("none", "pose source to compensate ego motion with (mot/*/pose/<source>), or none")
    eos_from: str = setting("detector_replay", "node whose end-of-stream messages end our streams")
    input_timeout: float = setting(
        5.0, "s the --eos-from node may publish detections that never arrive before we warn (pipeline/watch.py)"
    )
    end_timeout: float = setting(
        10.0, "seconds to wait, after a stream's end arrived, for frames still missing before ending it without them"
    )
    snapshot_period: float = setting(
        0.5,
        "s between a stream's snapshots (mot/@state/<name>/<stream>; also at its end): a restarted tracker continues "
        "from the last one and tracks the frames after it again from the publishers' caches",
    )
    keep_warm_ms: float = setting(
        5.0,
        "keep the frame path warm: in the last quarter of the usual interval between frames (and up to three "
        "intervals after the last one), track the last frame again every N ms on a scratch tracker, so that the "
        "next frame finds the code and data in the CPU's caches (lower latency at a low rate, for ~2.5 ms of CPU per "
        "frame at 10 Hz; nothing flat out or once the frames stop); 0: off",
    )
    streams: str = setting(
        "*",
        "comma-separated key-expression chunks selecting the streams to track (mot/<chunk>/...): trackers with "
        "disjoint selectors split a run's streams (a launch file's `replicas` + `shards`)",
    )


CONFIG = TrackerNodeConfig
