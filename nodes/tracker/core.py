"""The AB3DMOT tracking core: a 3D constant-velocity Kalman filter per track plus association.

Pure: no zenoh, no files. One `Tracker` tracks one category of one stream; call `update()` once
per frame, also for frames without detections.

Frame. Boxes are rows `x y z l w h yaw` in the ego frame (x forward, y left, z up; geometric
centre; see `pipeline.geometry`). The filter state is `x y z yaw l w h vx vy vz` with velocities
per frame and (x, y, z) the centre of the box's bottom face, as in AB3DMOT (whose state is the
KITTI bottom centre): which point is filtered changes the estimates, so it is kept. `ego_pose` is the 4x4 pose world <- ego of the current frame; tracks
are kept in the current ego frame and moved with the ego motion between frames.

Modes (`TrackerConfig.mode`):
- "reference" behaves like the public AB3DMOT code: the assignment is solved on the whole
  affinity matrix and pairs below the threshold are dropped afterwards; the affinity matrix is
  float32; ego compensation moves only the track centres, with the rotation R_{k-1} R_k^T
  computed in the frame of `reference_body_from_ego` (AB3DMOT's IMU frame).
- "default" fixes those flaws: pairs below the threshold are forbidden before the assignment;
  the ego motion is applied as the exact rigid transform inv(T_k) T_{k-1} to position, heading,
  velocity and covariance; the Mahalanobis yaw difference is wrapped properly.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from nodes.tracker import kalman
from nodes.tracker.kalman import MEAS_DIM, STATE_DIM
from pipeline import geometry

Metric = Literal["iou_3d", "giou_3d", "iou_bev", "giou_bev", "dist_3d", "dist_2d", "m_dis"]
Algorithm = Literal["hungar", "greedy"]
Mode = Literal["default", "reference"]

_FORBIDDEN = 1e6  # cost of a gated pair in the default mode's assignment


@dataclass(frozen=True)
class TrackerConfig:
    """Association and life-cycle settings of one category.

    threshold: minimum affinity of an accepted pair. For the distance metrics (`dist_3d`,
    `dist_2d`, `m_dis`) affinity is the negative distance, so `-2.0` means "closer than 2 m".
    """

    category: str = "Car"
    metric: Metric = "giou_3d"
    algorithm: Algorithm = "hungar"
    threshold: float = -0.2
    min_hits: int = 3
    max_age: int = 2
    mode: Mode = "default"
    # Default mode only: a coasted track (output as its prediction, no detection this frame) is
    # given the last detection's score minus this per frame since its last update. AB3DMOT
    # repeats the last score, so unsupported predictions rank like confirmed boxes when the
    # evaluation thresholds by score. Units of the detector's score (PointRCNN: logits).
    coast_score_penalty: float = 0.0
    # Kalman filter noise, as AB3DMOT: P0 = 10 I with the velocity block x1000, Q = I with the
    # velocity block x0.01, R = I.
    initial_covariance: float = 10.0
    initial_velocity_covariance_factor: float = 1000.0
    process_noise: float = 1.0
    process_velocity_noise_factor: float = 0.01
    measurement_noise: float = 1.0

    @classmethod
    def for_category(cls, category: str, mode: Mode = "default", **overrides) -> TrackerConfig:
        """AB3DMOT's settings tuned for PointRCNN detections on KITTI (the coast penalty tuned on
        the KITTI train split; the reference mode has none)."""
        try:
            base = POINTRCNN_SETTINGS[category]
        except KeyError:
            raise ValueError(
                f"no tracker settings for category '{category}' (known: {', '.join(POINTRCNN_SETTINGS)})"
            ) from None
        if mode == "reference":
            base = replace(base, coast_score_penalty=0.0)
        return replace(base, mode=mode, **overrides)


POINTRCNN_SETTINGS = {
    "Car": TrackerConfig("Car", "giou_3d", "hungar", -0.2, min_hits=3, max_age=2, coast_score_penalty=1.0),
    "Pedestrian": TrackerConfig(
        "Pedestrian", "giou_3d", "greedy", -0.4, min_hits=1, max_age=4, coast_score_penalty=2.0
    ),
    "Cyclist": TrackerConfig("Cyclist", "dist_3d", "hungar", -2.0, min_hits=3, max_age=4, coast_score_penalty=2.0),
}


@dataclass
class FrameDetections:
    """Detections of one frame: boxes (N, 7) ego frame, scores (N,), and per-detection float
    `extras` (N, K) that a track carries from the last detection that updated it."""

    boxes: np.ndarray
    scores: np.ndarray
    extras: np.ndarray | None = None

    @classmethod
    def empty(cls, extra_dim: int = 0) -> FrameDetections:
        return cls(np.zeros((0, 7)), np.zeros(0), np.zeros((0, extra_dim)))

    def __len__(self) -> int:
        return len(self.boxes)


@dataclass
class TrackSet:
    """Tracks output in one frame (newest first, as AB3DMOT writes them)."""

    ids: np.ndarray
    boxes: np.ndarray
    velocities: np.ndarray
    scores: np.ndarray
    extras: np.ndarray
    hits: np.ndarray
    time_since_update: np.ndarray
    age: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


def _track_dtype(extra_dim: int) -> np.dtype:
    """One record per live track; kept in creation order. Covariances are kept beside it."""
    return np.dtype(
        [
            ("x", np.float64, STATE_DIM),
            ("id", np.int64),
            ("hits", np.int64),
            ("time_since_update", np.int64),
            ("age", np.int64),
            ("score", np.float64),
            ("extras", np.float64, (extra_dim,)),
        ]
    )


class Tracker:
    """AB3DMOT for one category. See the module docstring for frames and modes."""

    def __init__(
        self,
        config: TrackerConfig,
        id_source: Iterator[int] | None = None,
        extra_dim: int = 0,
        reference_body_from_ego: np.ndarray | None = None,
    ):
        self.config = config
        self.id_source = id_source if id_source is not None else itertools.count(1)
        self.extra_dim = extra_dim
        self.body_from_ego = (
            np.eye(4) if reference_body_from_ego is None else np.asarray(reference_body_from_ego, float)
        )
        self.frame_count = 0
        self.tracks = np.zeros(0, _track_dtype(extra_dim))
        self.P = np.zeros((0, STATE_DIM, STATE_DIM))
        self._last_pose: np.ndarray | None = None
        self._F = np.eye(STATE_DIM)
        self._F[:3, 7:] = np.eye(3)
        self._Q = np.eye(STATE_DIM) * config.process_noise
        self._Q[7:, 7:] *= config.process_velocity_noise_factor
        self._P0 = np.eye(STATE_DIM) * config.initial_covariance
        self._P0[7:, 7:] *= config.initial_velocity_covariance_factor
        self._R = np.eye(MEAS_DIM) * config.measurement_noise
        e = self.tracks
        self._no_tracks = TrackSet(
            e["id"],
            np.zeros((0, 7)),
            np.zeros((0, 3)),
            e["score"],
            e["extras"],
            e["hits"],
            e["time_since_update"],
            e["age"],
        )

    # -- state -----------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything `update` depends on besides the config and the ids, as plain values and
        arrays (the tracker node's snapshots, nodes/tracker/snapshot.py)."""
        return {
            "frame_count": self.frame_count,
            "tracks": self.tracks,
            "P": self.P,
            "last_pose": self._last_pose,
            "body_from_ego": self.body_from_ego,
        }

    def restore(self, state: dict) -> None:
        """Continue from a `state()`: the next `update` gives what it would have given then."""
        self.frame_count = int(state["frame_count"])
        self.tracks = np.asarray(state["tracks"], dtype=self.tracks.dtype).copy()
        self.P = np.asarray(state["P"], dtype=float).reshape(len(self.tracks), STATE_DIM, STATE_DIM).copy()
        self._last_pose = None if state["last_pose"] is None else np.asarray(state["last_pose"], float).copy()
        self.body_from_ego = np.asarray(state["body_from_ego"], float).copy()

    # -- per frame -------------------------------------------------------------------------
    def update(self, detections: FrameDetections, ego_pose: np.ndarray | None = None) -> TrackSet:
        """Advance one frame with this frame's detections; return the tracks to output."""
        self.frame_count += 1
        dets = self._checked(detections)
        if len(self.tracks):
            self._predict()
            if ego_pose is not None and self._last_pose is not None:
                self._compensate_ego(np.asarray(ego_pose, float))
        if ego_pose is not None:
            self._last_pose = np.asarray(ego_pose, float)
        if len(dets):
            det_meas = kalman.measurements_from_boxes(dets.boxes)
            matches, unmatched = self._associate(dets)
            if len(matches):
                self._correct(matches, det_meas, dets)
            if len(unmatched):
                self._birth(det_meas[unmatched], dets.scores[unmatched], dets.extras[unmatched])
        if not len(self.tracks):
            return self._no_tracks
        return self._output_and_prune()

    def _checked(self, d: FrameDetections) -> FrameDetections:
        boxes, scores, extras = d.boxes, d.scores, d.extras
        if extras is None:
            extras = np.zeros((len(boxes), self.extra_dim))
        shapes_ok = (
            isinstance(boxes, np.ndarray)
            and boxes.ndim == 2
            and boxes.shape[1] == 7
            and isinstance(scores, np.ndarray)
            and scores.shape == (len(boxes),)
            and isinstance(extras, np.ndarray)
            and extras.shape == (len(boxes), self.extra_dim)
        )
        if not shapes_ok:
            raise ValueError(
                f"detections need boxes (N, 7), scores (N,) and extras (N, {self.extra_dim}) arrays; got "
                f"{np.shape(boxes)}, {np.shape(scores)}, {np.shape(extras)}"
            )
        return FrameDetections(
            boxes.astype(float, copy=False), scores.astype(float, copy=False), extras.astype(float, copy=False)
        )

    def _predict(self) -> None:
        t = self.tracks
        kalman.predict(t["x"], self.P, self._Q)
        t["time_since_update"] += 1
        t["age"] += 1

    def _compensate_ego(self, pose: np.ndarray) -> None:
        x = self.tracks["x"]
        if self.config.mode == "reference":
            B, Binv = self.body_from_ego, np.linalg.inv(self.body_from_ego)
            prev, cur = B @ self._last_pose @ Binv, B @ pose @ Binv
            R_prev, t_prev, R_cur, t_cur = prev[:3, :3], prev[:3, 3], cur[:3, :3], cur[:3, 3]
            p = x[:, :3] @ B[:3, :3].T + B[:3, 3]
            p = p @ (R_prev @ R_cur.T).T + R_cur.T @ (t_prev - t_cur)
            x[:, :3] = p @ Binv[:3, :3].T + Binv[:3, 3]
            return
        delta = np.linalg.solve(pose, self._last_pose)  # ego_{k-1} -> ego_k
        R, tr = delta[:3, :3], delta[:3, 3]
        x[:, :3] = x[:, :3] @ R.T + tr
        x[:, 7:] = x[:, 7:] @ R.T
        heading = np.stack([np.cos(x[:, 3]), np.sin(x[:, 3]), np.zeros(len(x))], axis=1) @ R.T
        x[:, 3] = np.arctan2(heading[:, 1], heading[:, 0])
        J = np.eye(STATE_DIM)
        J[:3, :3] = R
        J[7:, 7:] = R
        self.P = J @ self.P @ J.T

    # -- association -----------------------------------------------------------------------
    def affinity(self, det_boxes: np.ndarray) -> np.ndarray:
        """Affinity (N detections, T tracks) of the configured metric (higher is better)."""
        trk_boxes = kalman.boxes_from_states(self.tracks["x"])
        metric = self.config.metric
        if metric == "giou_3d":
            aff = geometry.boxes_giou3d(det_boxes, trk_boxes)
        elif metric == "iou_3d":
            aff = geometry.boxes_iou3d(det_boxes, trk_boxes)
        elif metric == "giou_bev":
            aff = geometry.boxes_giou_bev(det_boxes, trk_boxes)
        elif metric == "iou_bev":
            aff = geometry.boxes_iou_bev(det_boxes, trk_boxes)
        elif metric == "dist_3d":
            aff = -geometry.boxes_center_distance(det_boxes, trk_boxes)
        elif metric == "dist_2d":
            aff = -geometry.boxes_ground_distance(det_boxes, trk_boxes)
        elif metric == "m_dis":
            aff = -self._mahalanobis(det_boxes)
        else:
            raise ValueError(f"unknown affinity metric '{metric}'")
        return aff.astype(np.float32) if self.config.mode == "reference" else aff

    def _mahalanobis(self, det_boxes: np.ndarray) -> np.ndarray:
        diff = kalman.measurements_from_boxes(det_boxes)[:, None, :] - self.tracks["x"][None, :, :MEAS_DIM]
        yaw = diff[..., 3]
        if self.config.mode == "reference":
            yaw = np.where(yaw > np.pi / 2, yaw - np.pi, yaw)
            yaw = np.where(yaw < -np.pi / 2, yaw + np.pi, yaw)
        else:
            yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
        diff[..., 3] = yaw
        S_inv = np.linalg.inv(self.P[:, :MEAS_DIM, :MEAS_DIM] + self._R)
        return np.sqrt(np.maximum(np.einsum("ntk,tkl,ntl->nt", diff, S_inv, diff), 0.0))

    def _associate(self, dets: FrameDetections) -> tuple[np.ndarray, np.ndarray]:
        """Return matched (detection, track) pairs (M, 2) and unmatched detection indices, the
        latter in AB3DMOT's order (unassigned first, then those dropped by the threshold)."""
        n, t = len(dets), len(self.tracks)
        if n == 0 or t == 0:
            return np.zeros((0, 2), np.int64), np.arange(n)
        aff = self.affinity(dets.boxes)
        thr = self.config.threshold
        reference = self.config.mode == "reference"
        if self.config.algorithm == "hungar":
            cost = -aff if reference else np.where(aff >= thr, -aff.astype(float), _FORBIDDEN)
            rows, cols = linear_sum_assignment(cost)
            pairs = np.stack([rows, cols], axis=1)
        elif self.config.algorithm == "greedy":
            pairs = _greedy(aff if reference else np.where(aff >= thr, aff, -np.inf))
        else:
            raise ValueError(f"unknown association algorithm '{self.config.algorithm}'")
        assigned = np.zeros(n, bool)
        assigned[pairs[:, 0]] = True
        keep = aff[pairs[:, 0], pairs[:, 1]] >= thr
        unmatched = np.concatenate([np.flatnonzero(~assigned), pairs[~keep, 0]])
        return pairs[keep], unmatched

    # -- filter update, birth, output ------------------------------------------------------
    def _correct(self, matches: np.ndarray, det_meas: np.ndarray, dets: FrameDetections) -> None:
        t = self.tracks
        d_idx, t_idx = matches[:, 0], matches[:, 1]
        kalman.update(t["x"], self.P, np.ascontiguousarray(t_idx), np.ascontiguousarray(det_meas[d_idx]), self._R)
        t["time_since_update"][t_idx] = 0
        t["hits"][t_idx] += 1
        t["score"][t_idx] = dets.scores[d_idx]
        t["extras"][t_idx] = dets.extras[d_idx]

    def _birth(self, meas: np.ndarray, scores: np.ndarray, extras: np.ndarray) -> None:
        k = len(meas)
        born = np.zeros(k, self.tracks.dtype)
        born["x"][:, :MEAS_DIM] = meas
        born["id"] = [next(self.id_source) for _ in range(k)]
        born["hits"] = 1
        born["score"] = scores
        born["extras"] = extras
        n = len(self.tracks)
        tracks, P = np.empty(n + k, self.tracks.dtype), np.empty((n + k, STATE_DIM, STATE_DIM))
        tracks[:n], tracks[n:] = self.tracks, born
        P[:n], P[n:] = self.P, self._P0
        self.tracks, self.P = tracks, P

    def _output_and_prune(self) -> TrackSet:
        t, cfg = self.tracks, self.config
        since_update = t["time_since_update"]
        shown = (since_update < cfg.max_age) & ((t["hits"] >= cfg.min_hits) | (self.frame_count <= cfg.min_hits))
        out = t[np.flatnonzero(shown)[::-1]]
        x = out["x"]
        scores = (
            out["score"] - cfg.coast_score_penalty * out["time_since_update"] if cfg.mode == "default" else out["score"]
        )
        result = TrackSet(
            out["id"],
            kalman.boxes_from_states(x),
            x[:, 7:],
            scores,
            out["extras"],
            out["hits"],
            out["time_since_update"],
            out["age"],
        )
        alive = since_update < cfg.max_age
        if not alive.all():
            self.tracks, self.P = t[alive], self.P[alive]
        return result


def _greedy(aff: np.ndarray) -> np.ndarray:
    """AB3DMOT's greedy matching: pairs in order of decreasing affinity, each detection and
    track used once. Pairs with affinity -inf (gated) are never taken."""
    n, t = aff.shape
    order = np.argsort(-aff.reshape(-1))
    det_used = np.zeros(n, bool)
    trk_used = np.zeros(t, bool)
    pairs = []
    flat = aff.reshape(-1)
    for k in order:
        if flat[k] == -np.inf:
            break
        d, j = divmod(int(k), t)
        if not det_used[d] and not trk_used[j]:
            det_used[d] = trk_used[j] = True
            pairs.append((d, j))
            if len(pairs) == min(n, t):
                break
    return np.array(pairs, np.int64).reshape(-1, 2)


class IdCounter:
    """The track ids of a stream, shared by its categories: `next_id` is the next one handed out."""

    def __init__(self, first_id: int = 1):
        self.next_id = first_id

    def __iter__(self) -> IdCounter:
        return self

    def __next__(self) -> int:
        self.next_id += 1
        return self.next_id - 1


class StreamTracker:
    """One `Tracker` per category of one stream, with track ids unique across the categories
    (one shared counter, as in AB3DMOT's result files)."""

    def __init__(
        self,
        configs: list[TrackerConfig],
        extra_dim: int = 0,
        reference_body_from_ego: np.ndarray | None = None,
        first_id: int = 1,
    ):
        self.ids = IdCounter(first_id)
        self.trackers = {c.category: Tracker(c, self.ids, extra_dim, reference_body_from_ego) for c in configs}

    def update(self, detections: dict[str, FrameDetections], ego_pose: np.ndarray | None = None) -> dict[str, TrackSet]:
        """Advance every category one frame (categories without detections get none)."""
        return {
            category: tracker.update(detections.get(category) or FrameDetections.empty(tracker.extra_dim), ego_pose)
            for category, tracker in self.trackers.items()
        }
