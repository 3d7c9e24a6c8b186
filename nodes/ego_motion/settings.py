"""The ego_motion node's settings, KISS-ICP's included: its command-line options and launch-file
keys (pipeline/config.py)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import NodeSettings, nested, setting


@dataclass(frozen=True)
class EgoMotionConfig:
    """KISS-ICP settings (its defaults for a 64-beam car LiDAR) and the reliability checks; the
    ego_motion node offers each as a command-line option and launch-file key."""

    frame_period: float = setting(0.1, "s between frames; point times are scaled by it for deskewing")
    max_range: float = setting(100.0, "m, points beyond are dropped (KISS-ICP default)")
    min_range: float = setting(3.0, "m, drops returns from the ego vehicle itself")
    voxel_size: float = setting(1.0, "m, KISS-ICP's map voxel (its default: max_range / 100)")
    max_points_per_voxel: int = setting(
        10, "KISS-ICP map points per voxel (its default 20; 10 keeps the median update under 70 ms here)"
    )
    max_iterations: int = setting(500, "KISS-ICP ICP iterations at most")
    convergence: float = setting(1e-4, "KISS-ICP ICP convergence criterion")
    threads: int = setting(0, "KISS-ICP threads; 0 = all cores")
    deskew: bool = setting(True, "deskew scans with their per-point times")
    min_points: int = setting(500, "a scan with fewer valid points is not registered (pose predicted)")
    normal_neighbours: int = setting(12, "k nearest neighbours for the surface normals of the degeneracy check")
    min_observability: float = setting(0.03, "below: some translation is unconstrained (see the module doc)")
    max_jump: float = setting(1.0, "m, largest accepted distance from the constant-velocity prediction")
    max_jump_angle: float = setting(5.0, "degrees, the same for the rotation (the synthetic roundabout needs 3)")


@dataclass(frozen=True, kw_only=True)
class EgoMotionNodeConfig(NodeSettings):
    name: str = setting("ego_motion", "node name on the bus")
    source: str = setting("kiss-icp", "pose source name to publish under (mot/<stream>/pose/<source>)")
    eos_from: str = setting("detector_replay", "node whose end-of-stream messages end our streams")
    inbox: int = setting(8, "scans queued (~2 MB each) before the replay waits: it runs at the odometry's pace")
    core: EgoMotionConfig = nested(EgoMotionConfig)


CONFIG = EgoMotionNodeConfig
