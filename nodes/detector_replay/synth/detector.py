"""A PointRCNN-like 3D detector model: misses, box noise, false positives and scores.

Calibrated against the PointRCNN detections shipped with AB3DMOT on the KITTI training split
(`../shared/kitti/detections`, matched to the labels by 3D IoU): recall falls with distance
(Car ~0.95 up to 40 m, 0.83 at 40-60 m, 0.4 at 60-100 m; Pedestrian 0.9 up to 20 m, 0.6 at
20-30 m, 0.35 at 30-40 m, 0.13 at 40-60 m; Cyclist 0.99 / 0.74 / 0.4 / 0.1) and with occlusion; true positives score high (Car median ~11 near, ~4 beyond 45 m;
Pedestrian ~4; Cyclist ~5), clutter low (medians around 0, a tail to ~8). Misses and score
noise are correlated over time per object (AR(1)), so objects drop out for several frames as
with a real detector. The detector sees what the camera sees (KITTI's detections cover the
camera field of view only); Vans are found by the Car detector, less reliably.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from nodes.detector_replay.synth.labels import FrameView
from nodes.detector_replay.synth.rig import Rig, observation_angle, transform_boxes
from nodes.detector_replay.synth.scene import Scene
from pipeline.formats.kitti import DETECTION_TYPE_IDS
from pipeline.geometry import box_corners_bev

DETECTOR_OF_TYPE = {"Car": "Car", "Van": "Car", "Pedestrian": "Pedestrian", "Cyclist": "Cyclist"}


@dataclass(frozen=True)
class ClassDetectorConfig:
    """Per-category behaviour. Noise in the LiDAR frame (x forward, y left, z up)."""

    recall: float  # at short range, unoccluded
    range_50: float  # m where the distance factor of the recall is 0.5
    range_width: float  # m, softness of that fall-off (logistic)
    position_std: tuple[float, float, float]  # m at 0 m range; grows with range (see range_noise_scale)
    size_std: tuple[float, float, float]  # m, l w h
    yaw_std: float  # rad
    flip_probability: float  # heading off by pi
    score_near: float  # mean true-positive score up to score_flat_range
    score_slope: float  # loss of mean score per metre beyond it
    score_std: float
    score_max: float
    fp_rate: float  # clutter detections per frame anywhere in view
    fp_score_log_mean: float  # clutter scores are -1 + lognormal(mean, std)
    fp_score_log_std: float
    ghost_sources: int  # static spots (poles, trees, walls) that fire repeatedly as this class
    fp_size: tuple[float, float, float]  # l w h of clutter boxes


CLASS_DEFAULTS = {
    "Car": ClassDetectorConfig(
        recall=0.96,
        range_50=62.0,
        range_width=7.0,
        position_std=(0.11, 0.06, 0.05),
        size_std=(0.2, 0.07, 0.07),
        yaw_std=0.05,
        flip_probability=0.005,
        score_near=12.0,
        score_slope=0.22,
        score_std=2.2,
        score_max=16.0,
        fp_rate=1.5,
        fp_score_log_mean=0.55,
        fp_score_log_std=1.0,
        ghost_sources=6,
        fp_size=(3.9, 1.6, 1.5),
    ),
    "Pedestrian": ClassDetectorConfig(
        recall=0.94,
        range_50=30.0,
        range_width=6.0,
        position_std=(0.06, 0.05, 0.05),
        size_std=(0.1, 0.08, 0.08),
        yaw_std=0.15,
        flip_probability=0.03,
        score_near=4.8,
        score_slope=0.10,
        score_std=1.0,
        score_max=6.5,
        fp_rate=0.8,
        fp_score_log_mean=0.0,
        fp_score_log_std=0.95,
        ghost_sources=8,
        fp_size=(0.8, 0.6, 1.7),
    ),
    "Cyclist": ClassDetectorConfig(
        recall=0.97,
        range_50=33.0,
        range_width=5.0,
        position_std=(0.06, 0.05, 0.06),
        size_std=(0.1, 0.1, 0.07),
        yaw_std=0.07,
        flip_probability=0.005,
        score_near=6.8,
        score_slope=0.20,
        score_std=1.5,
        score_max=9.5,
        fp_rate=0.3,
        fp_score_log_mean=0.05,
        fp_score_log_std=1.05,
        ghost_sources=4,
        fp_size=(1.7, 0.6, 1.7),
    ),
}


@dataclass(frozen=True)
class DetectorModelConfig:
    """The detector as a whole: per-class behaviour plus what all classes share."""

    classes: dict = field(default_factory=lambda: dict(CLASS_DEFAULTS))
    occlusion_recall: tuple[float, float, float, float] = (1.0, 0.93, 0.8, 0.5)  # factor per occlusion level
    truncation_recall: tuple[float, float, float] = (1.0, 0.95, 0.6)  # factor per truncation level
    van_recall: float = 0.7  # factor for vans seen by the Car detector
    van_score_penalty: float = 1.0  # and their mean score is this much lower
    min_visible: float = 0.1  # actors hidden more than this (behind a building, say) are never found
    score_occlusion_penalty: float = 3.0  # mean score lost when fully occluded (scaled by hidden share)
    score_flat_range: float = 15.0  # m
    range_noise_scale: float = 40.0  # m: position noise grows as (1 + range / this)
    outlier_probability: float = 0.05  # a box with 3x the position and size noise
    miss_correlation: float = 0.7  # AR(1) coefficient frame to frame of the miss / score processes
    ghost_fire_probability: float = 0.35  # per frame, while a ghost source is in view
    ghost_range: float = 40.0  # m, ghost sources further away stay quiet
    fp_range: tuple[float, float] = (4.0, 60.0)  # m, depth range of clutter detections


class DetectorModel:
    """Produces the detections of each frame from the camera's view of the scene."""

    def __init__(
        self,
        scene: Scene,
        rig: Rig,
        frames: int,
        rng: np.random.Generator,
        config: DetectorModelConfig = DetectorModelConfig(),
    ):
        self.scene, self.rig, self.config, self.rng = scene, rig, config, rng
        n = len(scene.actors)
        rho = config.miss_correlation
        self._miss = _ar1(rng, n, frames, rho)
        self._score = _ar1(rng, n, frames, rho)
        self._ghosts = self._pick_ghost_sources()

    def _pick_ghost_sources(self) -> dict:
        """Per class, fixed world boxes next to poles, tree trunks and building corners."""
        kinds, static = self.scene.static_kinds, self.scene.static_boxes
        thin = static[np.isin(kinds, ("pole", "tree_trunk"))]
        spots = [thin[:, :2]]
        for building in static[kinds == "building"]:
            spots.append(box_corners_bev(building[None])[0] + 1.5 * _outward(building))
        spots = np.concatenate(spots)
        out = {}
        for name, cls in self.config.classes.items():
            chosen = np.sort(self.rng.choice(len(spots), size=min(cls.ghost_sources, len(spots)), replace=False))
            size = np.array(cls.fp_size) * self.rng.uniform(0.9, 1.1, (len(chosen), 3))
            angle = self.rng.uniform(-math.pi, math.pi, len(chosen))
            reach = 0.3 + 0.5 * np.hypot(size[:, 0], size[:, 1])
            centre = spots[chosen] + reach[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
            out[name] = np.column_stack(
                [centre, size[:, 2] / 2, size, self.rng.uniform(-math.pi, math.pi, len(chosen))]
            )
        return out

    def detect(self, view: FrameView, world_from_lidar: np.ndarray) -> dict:
        """Detections of one frame per detector class: dict name -> columns for format_detections."""
        names, boxes, scores = [], [], []
        for name, cls in self.config.classes.items():
            found, found_scores = self._true_positives(view, name, cls)
            clutter, clutter_scores = self._clutter(view, name, cls, world_from_lidar)
            names += [name] * (len(found) + len(clutter))
            boxes += [found, clutter]
            scores += [found_scores, clutter_scores]
        rows = self._rows(view.frame, np.array(names, dtype=object), np.concatenate(boxes), np.concatenate(scores))
        return {
            name: {key: column[rows["name"] == name] for key, column in rows.items() if key != "name"}
            for name in self.config.classes
        }

    def _true_positives(self, view: FrameView, name: str, cls: ClassDetectorConfig):
        cfg, rng = self.config, self.rng
        types = self.scene.actor_types[view.actor_index]
        mine = np.flatnonzero(np.array([DETECTOR_OF_TYPE[t] == name for t in types], dtype=bool))
        actor = view.actor_index[mine]
        dist = view.distance[mine]
        p = cls.recall / (1.0 + np.exp((dist - cls.range_50) / cls.range_width))
        p = (
            p
            * np.array(cfg.occlusion_recall)[view.occluded_level[mine]]
            * np.array(cfg.truncation_recall)[view.truncated_level[mine]]
        )
        p = p * np.where(types[mine] == "Van", cfg.van_recall, 1.0) * (view.visible[mine] >= cfg.min_visible)
        hit = ndtr(self._miss[actor, view.frame]) < p
        mine, actor, dist = mine[hit], actor[hit], dist[hit]
        boxes = view.boxes[mine].copy()
        k = len(boxes)
        blow_up = np.where(rng.random(k) < cfg.outlier_probability, 3.0, 1.0)[:, None]
        scale = (1.0 + dist / cfg.range_noise_scale)[:, None] * blow_up
        boxes[:, 0:3] += rng.standard_normal((k, 3)) * np.array(cls.position_std) * scale
        boxes[:, 3:6] = np.maximum(boxes[:, 3:6] + rng.standard_normal((k, 3)) * np.array(cls.size_std) * blow_up, 0.2)
        flip = np.where(rng.random(k) < cls.flip_probability, math.pi, 0.0)
        boxes[:, 6] += rng.standard_normal(k) * cls.yaw_std + flip
        mean = cls.score_near - cls.score_slope * np.maximum(dist - cfg.score_flat_range, 0.0)
        mean = mean - cfg.score_occlusion_penalty * (1.0 - view.visible[mine])
        mean = mean - np.where(self.scene.actor_types[actor] == "Van", cfg.van_score_penalty, 0.0)
        scores = np.clip(mean + cls.score_std * self._score[actor, view.frame], -1.0, cls.score_max)
        return boxes, scores

    def _clutter(self, view: FrameView, name: str, cls: ClassDetectorConfig, world_from_lidar: np.ndarray):
        cfg, rng, rig = self.config, self.rng, self.rig
        # random clutter: somewhere on the ground inside the camera's view
        n = rng.poisson(cls.fp_rate)
        depth = rng.uniform(*cfg.fp_range, n)
        u = rng.uniform(0.0, rig.config.image_width, n)
        lateral = -(u - rig.config.principal_px[0]) * depth / rig.config.focal_px  # LiDAR y (left positive)
        size = np.array(cls.fp_size) * rng.uniform(0.85, 1.15, (n, 3))
        cam = np.array(rig.config.camera_in_lidar)
        ground = -self.scene.config.lidar_height
        random_boxes = np.column_stack(
            [cam[0] + depth, cam[1] + lateral, ground + size[:, 2] / 2, size, rng.uniform(-math.pi, math.pi, n)]
        )
        # ghost sources: static spots that keep producing this class when near and in view
        ghosts = transform_boxes(np.linalg.inv(world_from_lidar), self._ghosts[name])
        near = (np.hypot(ghosts[:, 0], ghosts[:, 1]) < cfg.ghost_range) & (ghosts[:, 0] > 1.0)
        fire = near & (rng.random(len(ghosts)) < cfg.ghost_fire_probability)
        boxes = np.concatenate([random_boxes, ghosts[fire]])
        scores = -1.0 + np.exp(rng.normal(cls.fp_score_log_mean, cls.fp_score_log_std, len(boxes)))
        return boxes, np.minimum(scores, cls.score_max)

    def _rows(self, frame: int, names: np.ndarray, boxes_lidar: np.ndarray, scores: np.ndarray) -> dict:
        """Detection columns of the boxes that show in the image, with the detector class in "name"."""
        _, clipped, valid = self.rig.image_boxes(self.rig.camera_corners(boxes_lidar))
        names, boxes_lidar, scores, clipped = names[valid], boxes_lidar[valid], scores[valid], clipped[valid]
        hwl, xyz, ry = self.rig.lidar_to_camera_boxes(boxes_lidar)
        return {
            "name": names,
            "frame": np.full(len(scores), frame),
            "type_id": np.array([DETECTION_TYPE_IDS[n] for n in names], dtype=np.int64),
            "bbox2d": clipped,
            "score": scores,
            "hwl": hwl,
            "xyz": xyz,
            "ry": ry,
            "alpha": observation_angle(xyz, ry),
        }


def _outward(box: np.ndarray) -> np.ndarray:
    """Unit vectors (4, 2) from a footprint's centre through its corners."""
    corners = box_corners_bev(box[None])[0] - box[:2]
    return corners / np.linalg.norm(corners, axis=1, keepdims=True)


def _ar1(rng: np.random.Generator, n: int, frames: int, rho: float) -> np.ndarray:
    """(n, frames) standard-normal AR(1) processes with lag-1 correlation rho."""
    noise = rng.standard_normal((n, max(frames, 1)))
    out = np.empty_like(noise)
    out[:, 0] = noise[:, 0]
    keep = math.sqrt(1.0 - rho * rho)
    for k in range(1, noise.shape[1]):
        out[:, k] = rho * out[:, k - 1] + keep * noise[:, k]
    return out
