"""The ego pose source: camera poses per frame in the first frame's camera frame, as ORB-SLAM3 writes them.

By default the poses are the scene's exact ego motion. `PoseSensorConfig` can add a drift like a
visual odometry's: each frame-to-frame motion gets a small random error in translation
(proportional to the distance moved) and in yaw, and the errors accumulate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PoseSensorConfig:
    translation_noise: float = 0.0  # std of the per-frame translation error, as a fraction of the distance moved
    yaw_noise_deg_per_m: float = 0.0  # std of the per-frame heading error per metre moved


def camera_poses(
    world_from_lidar: np.ndarray,
    cam_from_lidar: np.ndarray,
    rng: np.random.Generator,
    config: PoseSensorConfig = PoseSensorConfig(),
) -> np.ndarray:
    """(F, 4, 4) poses P_k = camera_0 <- camera_k from the LiDAR poses (F, 4, 4) in the world."""
    lidar = _with_drift(world_from_lidar, rng, config)
    lidar_from_cam = np.linalg.inv(cam_from_lidar)
    first = np.linalg.inv(lidar[0])
    return np.einsum("ij,jk,fkl,lm->fim", cam_from_lidar, first, lidar, lidar_from_cam)


def _with_drift(poses: np.ndarray, rng: np.random.Generator, config: PoseSensorConfig) -> np.ndarray:
    if config.translation_noise == 0.0 and config.yaw_noise_deg_per_m == 0.0:
        return poses
    out = poses.copy()
    for k in range(1, len(poses)):
        step = np.linalg.inv(poses[k - 1]) @ poses[k]
        moved = float(np.linalg.norm(step[:3, 3]))
        error = np.eye(4)
        yaw = math.radians(config.yaw_noise_deg_per_m) * moved * rng.standard_normal()
        error[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        error[:3, 3] = config.translation_noise * moved * rng.standard_normal(3)
        out[k] = out[k - 1] @ step @ error
    return out
