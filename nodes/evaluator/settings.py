"""The evaluator node's settings: its command-line options and launch-file keys (pipeline/config.py)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import NodeSettings, setting


@dataclass(frozen=True, kw_only=True)
class EvaluatorNodeConfig(NodeSettings):
    name: str = setting("evaluator", "node name on the bus")
    categories: str = setting("Car,Pedestrian,Cyclist", "comma-separated categories to evaluate")
    iou: str = setting("3d", "IoU kind", choices=("3d", "2d"))
    threshold: float | None = setting(None, "IoU threshold (none: 0.25 in 3D, 0.5 in 2D)")
    mode: str = setting("default", "evaluation mode", choices=("default", "reference"))
    period: float = setting(1.0, "seconds between running metrics messages (more, see --metrics-duty)")
    metrics_duty: float = setting(
        0.1, "the most of a core the running metrics take: the period grows when computing them takes longer"
    )
    tracks_from: str = setting(
        "tracker", "comma-separated nodes publishing the tracks and their end of stream", node_list=True
    )
    eos_from: str = setting("detector_replay", "node publishing the ground truth and its end of stream")
    end_timeout: float = setting(
        30.0,
        "after the replay's end of a stream: seconds the trackers may be gone from the bus before their tracks are given up",
    )
    wait_timeout: float = setting(
        120.0, "after the replay's end of a stream: seconds the trackers may stay silent (though alive) before that"
    )
    input_timeout: float = setting(
        5.0, "s the trackers may publish tracks that never arrive before we warn (pipeline/watch.py)"
    )
    inbox: int = setting(4096, "messages buffered before zenoh delivery (and so the publishers) wait for us")

    def __post_init__(self):
        if not 0 < self.metrics_duty <= 1:
            raise ValueError(f"metrics_duty must be in (0, 1] (a share of a core), found {self.metrics_duty}")


CONFIG = EvaluatorNodeConfig
