"""The sensor rig: a KITTI-like LiDAR + colour camera mount, its calibration and the projections.

Frames: `lidar` = the scene's ego frame (x forward, y left, z up, at the Velodyne); `camera` =
KITTI's rectified camera 0 frame (x right, y down, z forward), in which labels and detections
are written; the image is camera 2's (P2). `R0_rect` is the identity, so the rectified camera
axes are the LiDAR axes permuted (`pipeline.formats.kitti.CAM_TO_EGO`), and boxes move between
the two frames by a translation plus that permutation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.formats.kitti import CAM_TO_EGO, ego_to_kitti_boxes, format_calib, wrap_angle
from pipeline.geometry import box_corners

# the 12 edges of a box as corner index pairs (corner order of pipeline.geometry.box_corners)
BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


@dataclass(frozen=True)
class RigConfig:
    """KITTI-like mount and intrinsics (the numbers of KITTI's 2011-09-26 calibration, rounded)."""

    image_width: int = 1242
    image_height: int = 375
    focal_px: float = 721.5377
    principal_px: tuple[float, float] = (609.5593, 172.854)
    p2_offset: tuple[float, float, float] = (
        44.85728,
        0.2163791,
        0.002745884,
    )  # P2's last column: camera 2 sits beside camera 0
    camera_in_lidar: tuple[float, float, float] = (
        0.27,
        0.0,
        -0.08,
    )  # camera 0 origin in the LiDAR frame: ahead and lower
    imu_in_lidar: tuple[float, float, float] = (
        -0.81,
        0.32,
        -0.80,
    )  # IMU origin in the LiDAR frame: behind, left, lower
    near_plane: float = 0.1  # m, boxes are clipped here before projecting


class Rig:
    def __init__(self, config: RigConfig = RigConfig()):
        self.config = config
        fx = config.focal_px
        cx, cy = config.principal_px
        self.K = np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])
        self.P2 = np.concatenate([self.K, np.array(config.p2_offset, dtype=float)[:, None]], axis=1)
        self.R0_rect = np.eye(4)
        axes = CAM_TO_EGO.T  # camera <- lidar axes
        self.Tr_velo_to_cam = np.eye(4)
        self.Tr_velo_to_cam[:3, :3] = axes
        self.Tr_velo_to_cam[:3, 3] = -axes @ np.array(config.camera_in_lidar, dtype=float)
        self.Tr_imu_to_velo = np.eye(4)
        self.Tr_imu_to_velo[:3, 3] = config.imu_in_lidar
        self.cam_from_lidar = self.R0_rect @ self.Tr_velo_to_cam
        self.lidar_from_cam = np.linalg.inv(self.cam_from_lidar)
        # centre of camera 2 in the rectified camera frame: P2 = K [I | -c]
        self.image_centre = -np.linalg.solve(self.K, self.P2[:, 3])
        self.K_inv = np.linalg.inv(self.K)

    def calib_text(self) -> str:
        return format_calib(self.P2, self.R0_rect, self.Tr_velo_to_cam, self.Tr_imu_to_velo)

    # ------------------------------------------------------------------ boxes between frames

    def lidar_to_camera_boxes(self, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """LiDAR-frame boxes (N, 7) -> KITTI camera boxes (hwl, bottom-centre xyz, ry)."""
        # in the camera frame with the LiDAR's axes: only the origin moves
        shifted = np.array(boxes, dtype=float).reshape(-1, 7)
        shifted[:, :3] = (
            CAM_TO_EGO @ (self.cam_from_lidar[:3, :3] @ shifted[:, :3].T + self.cam_from_lidar[:3, 3:4])
        ).T
        return ego_to_kitti_boxes(shifted)

    def camera_corners(self, boxes_lidar: np.ndarray) -> np.ndarray:
        """Corners (N, 8, 3) of LiDAR-frame boxes in the camera frame."""
        corners = box_corners(boxes_lidar)
        return corners @ self.cam_from_lidar[:3, :3].T + self.cam_from_lidar[:3, 3]

    # ------------------------------------------------------------------ image boxes

    def image_boxes(self, corners_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """2D boxes of boxes given by camera-frame corners (N, 8, 3).

        Returns (full, clipped, valid): `full` the box of the projection of the part in front of
        the near plane (may reach beyond the image), `clipped` that box clipped to the image,
        `valid` whether anything of the box is in front of the camera and inside the image.
        """
        n = len(corners_cam)
        near = self.config.near_plane
        a, b = corners_cam[:, BOX_EDGES[:, 0]], corners_cam[:, BOX_EDGES[:, 1]]
        za, zb = a[..., 2], b[..., 2]
        crossing = (za - near) * (zb - near) < 0.0
        u = np.where(crossing, (near - za) / np.where(crossing, zb - za, 1.0), 0.0)
        cut = a + u[..., None] * (b - a)
        points = np.concatenate([corners_cam, cut], axis=1)
        usable = np.concatenate([corners_cam[..., 2] >= near, crossing], axis=1)
        pix = self.project(points.reshape(-1, 3)).reshape(n, points.shape[1], 2)
        big = 1e9
        x1 = np.where(usable, pix[..., 0], big).min(axis=1)
        y1 = np.where(usable, pix[..., 1], big).min(axis=1)
        x2 = np.where(usable, pix[..., 0], -big).max(axis=1)
        y2 = np.where(usable, pix[..., 1], -big).max(axis=1)
        full = np.stack([x1, y1, x2, y2], axis=1)
        w, h = self.config.image_width - 1.0, self.config.image_height - 1.0
        clipped = np.stack([np.clip(x1, 0, w), np.clip(y1, 0, h), np.clip(x2, 0, w), np.clip(y2, 0, h)], axis=1)
        valid = usable.any(axis=1) & (clipped[:, 2] - clipped[:, 0] > 1.0) & (clipped[:, 3] - clipped[:, 1] > 1.0)
        return full, clipped, valid

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> pixels (N, 2) in image 2 (points must be in front)."""
        homog = points_cam @ self.P2[:, :3].T + self.P2[:, 3]
        z = np.where(np.abs(homog[:, 2]) > 1e-9, homog[:, 2], 1e-9)
        return homog[:, :2] / z[:, None]

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Directions (N, 3) in the camera frame of the rays through pixels (N, 2) of image 2."""
        homog = np.concatenate([pixels, np.ones((len(pixels), 1))], axis=1)
        return homog @ self.K_inv.T


def observation_angle(xyz: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """KITTI's alpha: the yaw relative to the ray to the object, `ry - atan2(x, z)`."""
    return wrap_angle(ry - np.arctan2(xyz[:, 0], xyz[:, 2]))


def transform_boxes(transform: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Move upright boxes (N, 7) by a 4x4 transform that rotates about z only (frames of a flat scene)."""
    boxes = np.array(boxes, dtype=float).reshape(-1, 7)
    boxes[:, :3] = boxes[:, :3] @ transform[:3, :3].T + transform[:3, 3]
    boxes[:, 6] = wrap_angle(boxes[:, 6] + np.arctan2(transform[1, 0], transform[0, 0]))
    return boxes
