"""The detector_replay node's settings: its command-line options and launch-file keys (pipeline/config.py)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import NodeSettings, setting


@dataclass(frozen=True, kw_only=True)
class DetectorReplayConfig(NodeSettings):
    name: str = setting("detector_replay", "node name on the bus")
    data: str = setting(help="KITTI-layout dataset folder")
    detector: str = setting(
        "pointrcnn",
        "detection set DIR/detections/<detector>_<Category>/; none: publish no detections (an external detector does)",
    )
    categories: str = setting("Car,Pedestrian,Cyclist", "comma-separated categories to publish")
    seqs: str | None = setting(None, "comma-separated sequences (default: all in label_02/)")
    poses: str = setting("none", "pose source to publish on mot/<s>/pose/<source>", choices=("none", "orbslam3"))
    rate: float = setting(0.0, "frames per second; 0 = as fast as the reliable subscribers allow")
    interleave: bool = setting(
        False,
        "publish frame f of every sequence together (concurrent streams, a fleet) instead of one sequence after another",
    )
    wait_for: str = setting("", "comma-separated node names to wait for before the first frame", node_list=True)
    wait_timeout: float = setting(60.0, "seconds to wait for the --wait-for nodes")
    linger_for: str | None = setting(
        None, "comma-separated nodes to outlast after the last frame (default: the --wait-for nodes)", node_list=True
    )
    linger_timeout: float = setting(
        300.0, "seconds to wait, after the last frame, for the --linger-for nodes to finish"
    )


CONFIG = DetectorReplayConfig
NO_DETECTOR = "none"  # --detector none: ground truth (and poses, scans) without detections
