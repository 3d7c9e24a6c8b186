"""The camera labelling model: what a KITTI annotator would write for one frame.

For every actor the camera sees: its 2D box (projection of the 3D box, clipped to the image),
truncation (share of the projected box outside the image) and occlusion (share of the actor's
own pixels, sampled on a grid, whose ray hits a nearer box of an actor or of the static world
first). Objects behind the camera, outside the image or hidden almost entirely are not labelled;
far, tiny ones become DontCare regions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nodes.detector_replay.synth.rig import Rig, observation_angle, transform_boxes
from nodes.detector_replay.synth.scene import Scene


@dataclass(frozen=True)
class LabelModelConfig:
    """How the annotator works (ranges in metres from the LiDAR, shares in 0..1)."""

    max_range: float = 80.0  # m, nothing further away is labelled at all
    # smaller 2D boxes become DontCare regions; KITTI's train labels go down to ~13 px (16% of them
    # are below the 25 px under which the evaluation ignores unmatched tracker boxes)
    min_height_px: float = 12.0
    # beyond these ranges (m) objects become DontCare regions: KITTI was annotated in the LiDAR
    # point cloud, which has few points on far objects (train: 90% / 99% of its labels are nearer
    # than 57 / 76 m for cars, 30 / 50 m for pedestrians, 44 / 60 m for cyclists; this scene's long
    # sight lines would otherwise show far more far pedestrians and cyclists than KITTI's streets)
    type_range: tuple[tuple[str, float], ...] = (("Car", 70.0), ("Van", 70.0), ("Pedestrian", 40.0), ("Cyclist", 40.0))
    min_visible: float = 0.1  # actors with less of their pixels visible are not labelled
    occlusion_levels: tuple[float, float, float] = (0.2, 0.5, 0.8)  # occluded share -> level 0 / 1 / 2 / 3
    truncation_levels: tuple[float, float] = (0.1, 0.5)  # share outside the image -> level 0 / 1 / 2
    max_truncation: float = 0.9  # actors mostly outside the image are not labelled
    occlusion_grid: int = 8  # pixels sampled per side of a 2D box for the occlusion estimate


@dataclass
class FrameView:
    """What the camera sees of the actors in one frame (rows = actors in view)."""

    frame: int
    actor_index: np.ndarray  # index into Scene.actors
    boxes: np.ndarray  # (M, 7) in the LiDAR (ego) frame
    distance: np.ndarray  # m, ground distance from the LiDAR
    bbox2d: np.ndarray  # (M, 4) clipped to the image
    visible: np.ndarray  # share of the actor's pixels not hidden by nearer boxes
    truncation: np.ndarray  # share of the projected box outside the image
    label: np.ndarray  # KITTI type, "DontCare", or "" (in view but not labelled)
    occluded_level: np.ndarray  # int 0..3
    truncated_level: np.ndarray  # int 0..2


class CameraLabeller:
    """Samples the scene with the rig's camera: `view` per frame, then `label_rows` for the file."""

    def __init__(self, scene: Scene, rig: Rig, config: LabelModelConfig = LabelModelConfig()):
        self.scene, self.rig, self.config = scene, rig, config
        self._static_world = scene.static_boxes[scene.static_kinds != "parked_vehicle"]

    def view(self, frame: int, t: float) -> FrameView:
        cfg, rig = self.config, self.rig
        lidar_from_world = np.linalg.inv(self.scene.ego_pose(t))
        actors = transform_boxes(lidar_from_world, self.scene.actor_boxes(t))
        static = transform_boxes(lidar_from_world, self._static_world)
        nearby = np.flatnonzero(self._may_be_seen(actors))
        every = np.concatenate([actors[nearby], static[self._may_be_seen(static)]])
        full, clipped, valid = rig.image_boxes(rig.camera_corners(every))
        n = len(nearby)
        distance = np.hypot(actors[nearby, 0], actors[nearby, 1])
        truncation = 1.0 - _area(clipped[:n]) / np.maximum(_area(full[:n]), 1e-9)
        in_view = np.flatnonzero(valid[:n] & (distance <= cfg.max_range) & (truncation <= cfg.max_truncation))
        visible = _visible_share(rig, every, clipped, valid, in_view, cfg.occlusion_grid)
        idx = nearby[in_view]
        height = clipped[in_view, 3] - clipped[in_view, 1]
        types = self.scene.actor_types[idx]
        unsure = (height < cfg.min_height_px) | (distance[in_view] > self._type_range(types))
        label = np.where(unsure, "DontCare", types).astype(object)
        label[visible < cfg.min_visible] = ""
        return FrameView(
            frame=frame,
            actor_index=idx,
            boxes=actors[idx],
            distance=distance[in_view],
            bbox2d=clipped[in_view],
            visible=visible,
            truncation=truncation[in_view],
            label=label,
            occluded_level=np.searchsorted(np.array(cfg.occlusion_levels), 1.0 - visible, side="right"),
            truncated_level=np.searchsorted(np.array(cfg.truncation_levels), truncation[in_view], side="right"),
        )

    def _type_range(self, types: np.ndarray) -> np.ndarray:
        ranges = dict(self.config.type_range)
        return np.array([ranges.get(t, self.config.max_range) for t in types], dtype=float)

    def _may_be_seen(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (LiDAR frame) that may reach in front of the camera within range: the rest cannot be
        seen nor hide anything in range."""
        reach = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
        ahead = boxes[:, 0] + reach > self.rig.config.camera_in_lidar[0]
        return ahead & (np.hypot(boxes[:, 0], boxes[:, 1]) - reach <= self.config.max_range)

    def label_rows(self, view: FrameView) -> dict:
        """Columns of the label rows of one frame: objects by track id, then DontCare regions."""
        obj = np.flatnonzero((view.label != "") & (view.label != "DontCare"))
        obj = obj[np.argsort(self.scene.actor_ids[view.actor_index[obj]], kind="stable")]
        care = np.flatnonzero(view.label == "DontCare")
        hwl, xyz, ry = self.rig.lidar_to_camera_boxes(view.boxes[obj])
        return {
            "frame": np.full(len(obj) + len(care), view.frame),
            "track_id": np.concatenate([self.scene.actor_ids[view.actor_index[obj]], np.full(len(care), -1)]),
            "obj_type": np.concatenate([view.label[obj], view.label[care]]),
            "truncated": np.concatenate([view.truncated_level[obj], np.full(len(care), -1)]),
            "occluded": np.concatenate([view.occluded_level[obj], np.full(len(care), -1)]),
            "alpha": np.concatenate([observation_angle(xyz, ry), np.full(len(care), -10.0)]),
            "bbox2d": np.concatenate([view.bbox2d[obj], view.bbox2d[care]]),
            # DontCare rows carry KITTI's placeholder geometry
            "hwl": np.concatenate([hwl, np.full((len(care), 3), -1000.0)]),
            "xyz": np.concatenate([xyz, np.tile([-10.0, -1.0, -1.0], (len(care), 1))]),
            "ry": np.concatenate([ry, np.full(len(care), -1.0)]),
        }


def _area(boxes: np.ndarray) -> np.ndarray:
    return np.maximum(boxes[:, 2] - boxes[:, 0], 0.0) * np.maximum(boxes[:, 3] - boxes[:, 1], 0.0)


def _visible_share(
    rig: Rig, boxes_lidar: np.ndarray, clipped: np.ndarray, valid: np.ndarray, targets: np.ndarray, grid: int
) -> np.ndarray:
    """Share of each target's sampled pixels whose ray reaches the target before any other box."""
    if len(targets) == 0:
        return np.zeros(0)
    steps = (np.arange(grid) + 0.5) / grid
    b = clipped[targets]
    u = b[:, 0:1] + steps[None, :] * (b[:, 2:3] - b[:, 0:1])  # (T, G)
    v = b[:, 1:2] + steps[None, :] * (b[:, 3:4] - b[:, 1:2])
    pixels = np.stack([np.repeat(u, grid, axis=1), np.tile(v, (1, grid))], axis=-1).reshape(-1, 2)
    rays = rig.pixel_rays(pixels).reshape(len(targets), grid * grid, 3)
    # boxes in the camera frame: centre, yaw about the camera's (downward) y axis, half sizes
    centre = boxes_lidar[:, :3] @ rig.cam_from_lidar[:3, :3].T + rig.cam_from_lidar[:3, 3]
    half = boxes_lidar[:, 3:6] / 2.0
    return _visible_share_kernel(rays, rig.image_centre, targets, centre, boxes_lidar[:, 6], half, clipped, valid)


@njit(cache=True)
def _ray_box(origin, direction, centre, yaw, half):
    """Distance along the ray to an upright box (camera frame, yaw about -y), or inf if missed."""
    c, s = math.cos(yaw), math.sin(yaw)
    # the box's local axes in camera coordinates: heading (l), left (w), up (h)
    axes = ((-s, 0.0, c), (-c, 0.0, -s), (0.0, -1.0, 0.0))
    near, far = -1e30, 1e30
    for k in range(3):
        ax = axes[k]
        o = (origin[0] - centre[0]) * ax[0] + (origin[1] - centre[1]) * ax[1] + (origin[2] - centre[2]) * ax[2]
        d = direction[0] * ax[0] + direction[1] * ax[1] + direction[2] * ax[2]
        if abs(d) < 1e-12:
            if abs(o) > half[k]:
                return math.inf
            continue
        t1, t2 = (-half[k] - o) / d, (half[k] - o) / d
        if t1 > t2:
            t1, t2 = t2, t1
        near, far = max(near, t1), min(far, t2)
        if near > far:
            return math.inf
    if far <= 0.0:
        return math.inf
    return max(near, 0.0)


@njit(cache=True)
def _visible_share_kernel(rays, origin, targets, centre, yaw, half, clipped, valid):
    out = np.ones(len(targets))
    n_boxes = len(centre)
    for i in range(len(targets)):
        me = targets[i]
        candidates = []
        for j in range(n_boxes):
            if (
                j != me
                and valid[j]
                and clipped[j, 0] < clipped[me, 2]
                and clipped[j, 2] > clipped[me, 0]
                and clipped[j, 1] < clipped[me, 3]
                and clipped[j, 3] > clipped[me, 1]
            ):
                candidates.append(j)
        own, seen = 0, 0
        for r in range(rays.shape[1]):
            ray = rays[i, r]
            hit = _ray_box(origin, ray, centre[me], yaw[me], half[me])
            if hit == math.inf:
                continue
            own += 1
            hidden = False
            for j in candidates:
                if _ray_box(origin, ray, centre[j], yaw[j], half[j]) < hit:
                    hidden = True
                    break
            if not hidden:
                seen += 1
        if own > 0:
            out[i] = seen / own
    return out
