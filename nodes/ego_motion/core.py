"""LiDAR ego-motion: KISS-ICP odometry with deskewing from per-point times and a degeneracy check.

Pure: no zenoh, no files. Feed one scan per frame to `EgoMotionEstimator.update(points, times)`;
it returns the pose world <- ego of that frame, where "world" is the ego frame at the first
frame's timestamp (so frame 0 is the identity) and the ego frame is the sensor's (x forward,
y left, z up).

Timing. Point times are seconds relative to the frame's timestamp (see
pipeline/formats/velodyne.py). Points are deskewed here, with KISS-ICP's own constant-velocity
motion estimate, to the sensor pose *at the frame timestamp* (KISS-ICP's built-in deskewing
moves them to the time of the scan's last point instead), so the returned pose belongs to the
same instant as the frame's detections.

Reliability. KISS-ICP never reports failure: in a scene that constrains a direction poorly (a
straight road between one long wall and empty space) point-to-point ICP silently keeps the
predicted motion or slides. Two checks mark such poses unreliable:
- observability: the smallest eigenvalue of the mean of n n^T over the registered points'
  surface normals n, scaled by 3 (1 = surfaces facing every direction equally, 0 = no surface
  constrains some translation direction);
- prediction jump: the registration moved the pose far from the constant-velocity prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from kiss_icp.config import KISSConfig
from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig
from kiss_icp.kiss_icp import KissICP

from nodes.ego_motion.lie import apply_twist_fractions, orthonormalize, rotation_angle, se3_log
from nodes.ego_motion.settings import EgoMotionConfig


@dataclass(frozen=True)
class EgoPoseEstimate:
    pose: np.ndarray  # 4x4 world <- ego at the frame timestamp
    reliable: bool
    observability: float  # 0..1, see the module doc
    jump: float  # m, distance of the registered pose from the constant-velocity prediction
    jump_angle: float  # degrees
    points: int  # points registered (after deskewing, range filter and voxelization)
    reason: str = ""  # why the pose is unreliable ("" when reliable)


class EgoMotionEstimator:
    """One LiDAR stream's odometry. Not thread-safe; one instance per stream."""

    def __init__(self, config: EgoMotionConfig = EgoMotionConfig()):
        self.config = config
        self.odometry = KissICP(_kiss_config(config))
        self.frames = 0

    def update(self, points: np.ndarray, times: np.ndarray | None) -> EgoPoseEstimate:
        """Register one scan: points (N, >=3) in the sensor frame at each point's capture time,
        times (N,) seconds relative to the frame timestamp (None: already deskewed)."""
        c = self.config
        xyz = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float64)
        if times is not None:
            times = np.asarray(times, dtype=np.float64).reshape(-1)
        finite = np.isfinite(
            xyz.sum(axis=1) + (0.0 if times is None else times)
        )  # finite sum <=> finite terms (bar overflow)
        if not finite.all():
            xyz = xyz[finite]
            times = None if times is None else times[finite]
        prediction = self.odometry.last_pose @ self.odometry.last_delta
        if len(xyz) < c.min_points:
            return self._predict_only(prediction, len(xyz))
        if c.deskew and times is not None and self.frames > 0:
            xyz = apply_twist_fractions(xyz, times / c.frame_period, se3_log(self.odometry.last_delta))
        _, source = self.odometry.register_frame(xyz, np.zeros(0))
        self.frames += 1
        pose = self.odometry.last_pose
        deviation = np.linalg.inv(prediction) @ pose
        jump, jump_angle = float(np.linalg.norm(deviation[:3, 3])), float(np.degrees(rotation_angle(deviation)))
        observability = translation_observability(source, c.normal_neighbours)
        reason = ""
        if self.frames > 2 and (jump > c.max_jump or jump_angle > c.max_jump_angle):
            reason = f"registration jumped {jump:.2f} m / {jump_angle:.1f} deg from the constant-velocity prediction"
        elif observability < c.min_observability:
            reason = f"degenerate geometry: translation observability {observability:.3f} < {c.min_observability}"
        return EgoPoseEstimate(pose.copy(), not reason, observability, jump, jump_angle, len(source), reason)

    def _predict_only(self, prediction: np.ndarray, n_points: int) -> EgoPoseEstimate:
        """Too few points to register: carry the constant-velocity prediction forward."""
        pose = orthonormalize(prediction)  # KISS-ICP aborts on a non-orthonormal pose
        self.odometry.last_pose = pose
        self.frames += 1
        return EgoPoseEstimate(
            pose.copy(),
            False,
            0.0,
            0.0,
            0.0,
            n_points,
            f"only {n_points} valid points (< {self.config.min_points}); pose predicted",
        )


def translation_observability(points: np.ndarray, neighbours: int) -> float:
    """3 x the smallest eigenvalue of mean(n n^T) over the points' surface normals (0..1)."""
    if len(points) < neighbours + 1:
        return 0.0
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    normals = np.asarray(cloud.normals)
    information = normals.T @ normals / len(normals)
    return float(3.0 * np.linalg.eigvalsh(information)[0])


def _kiss_config(c: EgoMotionConfig) -> KISSConfig:
    return KISSConfig(
        data=DataConfig(max_range=c.max_range, min_range=c.min_range, deskew=False),  # deskewed here
        mapping=MappingConfig(voxel_size=c.voxel_size, max_points_per_voxel=c.max_points_per_voxel),
        registration=RegistrationConfig(
            max_num_iterations=c.max_iterations, convergence_criterion=c.convergence, max_num_threads=c.threads
        ),
        adaptive_threshold=AdaptiveThresholdConfig(),
    )
