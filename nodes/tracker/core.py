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
  The filter's heading is KITTI's camera angle ry, handled in that convention (`kitti_heading`).
- "default" fixes those flaws: pairs below the threshold are forbidden before the assignment;
  the ego motion is applied as the exact rigid transform inv(T_k) T_{k-1} to position, heading,
  velocity and covariance; the Mahalanobis yaw difference is wrapped properly. Its improvements
  (two-stage association, track confidence, life cycle, noise, orientation handling: the
  `TrackerConfig` fields after `kitti_heading`) are each chosen per class by cross-validation
  (`mot3d tune`); all are off in the reference mode.

Online: `update()` sees one frame and returns that frame's tracks; nothing looks ahead.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from nodes.tracker import kalman, steps
from nodes.tracker.kalman import MEAS_DIM, STATE_DIM

Metric = Literal["iou_3d", "giou_3d", "iou_bev", "giou_bev", "dist_3d", "dist_2d", "m_dis"]
Algorithm = Literal["hungar", "greedy"]
Mode = Literal["default", "reference"]
ScoreMode = Literal["detection", "confidence"]
Orientation = Literal["turn_track", "turn_detection"]

_NO_AFFINITY, _NO_ROWS_F = np.zeros((0, 0)), np.zeros(0)
_GIVEN_METRICS = ("m_dis",)  # computed in numpy here, the others in the compiled frame (steps.METRICS)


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
    # Reference mode only (AB3DMOT's heading): the filter's heading is KITTI's camera angle
    # ry = -yaw - pi/2, corrected and wrapped in that convention, and a new track keeps its
    # detection's ry as given (`FrameDetections.kitti_ry`), unwrapped: the original writes such a
    # track's first row with ry outside [-pi, pi] (47 rows of the KITTI train split).
    kitti_heading: bool = False
    # --- default-mode improvements (each chosen per class by `mot3d tune`; all off = AB3DMOT) ---
    # Two-stage association: detections scoring below this are matched, after the others, only to
    # the tracks those left unmatched, and never start a track (None: one stage, every detection).
    low_score_threshold: float | None = None
    # Output score. "detection": the last detection's score (minus `coast_score_penalty` per missed
    # frame). "confidence": the track's confidence in log-odds, fused with each detection's as
    # independent evidence (softplus(c) += softplus(score), so it rises with every hit) and lowered
    # by `confidence_decay` per missed frame.
    score_mode: ScoreMode = "detection"
    confidence_decay: float = 0.0
    # Life cycle: a new track whose detection scores at least `birth_score` is confirmed at once
    # (else after `min_hits` hits); `output_coasted` False shows only tracks updated this frame.
    birth_score: float | None = None
    output_coasted: bool = True
    # A detection more than 90 deg off its track's heading: AB3DMOT turns the track's heading by pi
    # ("turn_track"); "turn_detection" turns the detection's instead, so a track keeps its heading
    # through a detector's half-turn flips (3D IoU cannot tell the two apart).
    orientation: Orientation = "turn_track"
    # Kalman noise as diagonals (state x y z yaw l w h vx vy vz; measurement the first 7), e.g.
    # estimated from training labels (mot3d.tuning.estimate_noise); None: the scalars above.
    process_noise_diag: tuple[float, ...] | None = None
    measurement_noise_diag: tuple[float, ...] | None = None
    initial_covariance_diag: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.mode == "reference" and self.improvements():
            raise ValueError(
                f"{self.category}: the reference mode is AB3DMOT's tracker; these default-mode settings "
                f"are not allowed in it: {', '.join(self.improvements())}"
            )
        if self.mode == "default" and self.kitti_heading:
            raise ValueError("kitti_heading reproduces AB3DMOT's heading arithmetic: reference mode only")
        for name, size in (("process_noise_diag", 10), ("measurement_noise_diag", 7), ("initial_covariance_diag", 10)):
            value = getattr(self, name)
            if value is not None and (len(value) != size or min(value) <= 0):
                raise ValueError(f"{name} needs {size} positive variances, got {value}")

    def improvements(self) -> list[str]:
        """The default-mode settings that differ from AB3DMOT's behaviour."""
        off = _AB3DMOT_BEHAVIOUR
        return [name for name, value in off.items() if getattr(self, name) != value]

    @classmethod
    def for_category(
        cls, category: str, mode: Mode = "default", compensated: bool = False, **overrides
    ) -> TrackerConfig:
        """The settings for PointRCNN detections: AB3DMOT's in the reference mode; in the default
        mode AB3DMOT's with the improvements `mot3d tune` selected for the class, with or without ego
        poses (`compensated`: the tracker gets them, so it sees the objects' own motion)."""
        try:
            base = POINTRCNN_SETTINGS[category]
        except KeyError:
            raise ValueError(
                f"no tracker settings for category '{category}' (known: {', '.join(POINTRCNN_SETTINGS)})"
            ) from None
        if mode == "reference":
            return replace(base, **{"kitti_heading": True, "mode": mode, **overrides})
        return replace(base, **{**DEFAULT_MODE_SETTINGS[category, bool(compensated)], "mode": mode, **overrides})


_AB3DMOT_BEHAVIOUR = dict(
    coast_score_penalty=0.0,
    low_score_threshold=None,
    score_mode="detection",
    confidence_decay=0.0,
    birth_score=None,
    output_coasted=True,
    orientation="turn_track",
    process_noise_diag=None,
    measurement_noise_diag=None,
    initial_covariance_diag=None,
)


# AB3DMOT's settings for PointRCNN on KITTI (the reference mode's; the default mode's starting point)
POINTRCNN_SETTINGS = {
    "Car": TrackerConfig("Car", "giou_3d", "hungar", -0.2, min_hits=3, max_age=2),
    "Pedestrian": TrackerConfig("Pedestrian", "giou_3d", "greedy", -0.4, min_hits=1, max_age=4),
    "Cyclist": TrackerConfig("Cyclist", "dist_3d", "hungar", -2.0, min_hits=3, max_age=4),
}

# The default mode's changes to them per (class, with ego poses): what `mot3d tune --data
# ../shared/kitti` (cross-validation by sequence, mot3d/tuning.py) selects on the whole KITTI train
# split, without ego poses (`--ego none`) and with them (`--ego orbslam3`). Every other improvement
# (two-stage association, birth score, hiding coasted tracks, orientation handling, Kalman noise
# from the labels) did not win there and stays off. The README has the cross-validated figures.
DEFAULT_MODE_SETTINGS = {
    ("Car", False): dict(min_hits=1, score_mode="confidence", confidence_decay=0.5),
    ("Car", True): dict(min_hits=1, score_mode="confidence", confidence_decay=8.0),
    ("Pedestrian", False): dict(metric="giou_bev", threshold=-0.2, max_age=6, coast_score_penalty=2.0),
    ("Pedestrian", True): dict(threshold=-0.6, coast_score_penalty=2.0),
    ("Cyclist", False): dict(score_mode="confidence", confidence_decay=8.0),
    ("Cyclist", True): dict(score_mode="confidence", confidence_decay=8.0),
}


@dataclass
class FrameDetections:
    """Detections of one frame: boxes (N, 7) ego frame, scores (N,), and per-detection float
    `extras` (N, K) that a track carries from the last detection that updated it. `kitti_ry`
    (optional, N): each detection's KITTI camera heading as the detector wrote it, which the
    reference mode filters (else derived from the yaw, wrapped)."""

    boxes: np.ndarray
    scores: np.ndarray
    extras: np.ndarray | None = None
    kitti_ry: np.ndarray | None = None

    @classmethod
    def empty(cls, extra_dim: int = 0) -> FrameDetections:
        return cls(np.zeros((0, 7)), np.zeros(0), np.zeros((0, extra_dim)))

    def __len__(self) -> int:
        return len(self.boxes)


@dataclass
class TrackSet:
    """Tracks output in one frame (newest first, as AB3DMOT writes them). `kitti_ry`: with
    `kitti_heading`, each track's heading as the filter holds it (KITTI camera angle, possibly
    outside [-pi, pi] in a track's first frame), else None."""

    ids: np.ndarray
    boxes: np.ndarray
    velocities: np.ndarray
    scores: np.ndarray
    extras: np.ndarray
    hits: np.ndarray
    time_since_update: np.ndarray
    age: np.ndarray
    kitti_ry: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)


# One record per live track, kept in creation order; covariances and the detections' extras are
# kept beside it (a record of one fixed layout: the compiled steps see one type for every tracker).
TRACK_DTYPE = np.dtype(
    [
        ("x", np.float64, STATE_DIM),
        ("id", np.int64),
        ("hits", np.int64),
        ("time_since_update", np.int64),
        ("age", np.int64),
        ("confirmed", np.bool_),
        ("score", np.float64),  # the last detection's score
        ("confidence", np.float64),  # log-odds (score_mode "confidence")
    ]
)


def _diagonal(values, default: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(default if values is None else np.diag(np.asarray(values, float)), float)


def checked_detections(d: FrameDetections, extra_dim: int) -> FrameDetections:
    """The detections with float arrays of the shapes the core needs (extras zeros when absent),
    or a ValueError naming the shapes."""
    boxes, scores, extras = d.boxes, d.scores, d.extras
    if extras is None:
        extras = np.zeros((len(boxes), extra_dim))
    shapes_ok = (
        isinstance(boxes, np.ndarray)
        and boxes.ndim == 2
        and boxes.shape[1] == 7
        and isinstance(scores, np.ndarray)
        and scores.shape == (len(boxes),)
        and isinstance(extras, np.ndarray)
        and extras.shape == (len(boxes), extra_dim)
        and (d.kitti_ry is None or np.shape(d.kitti_ry) == (len(boxes),))
    )
    if not shapes_ok:
        raise ValueError(
            f"detections need boxes (N, 7), scores (N,) and extras (N, {extra_dim}) arrays; got "
            f"{np.shape(boxes)}, {np.shape(scores)}, {np.shape(extras)}"
        )
    return FrameDetections(
        boxes.astype(float, copy=False), scores.astype(float, copy=False), extras.astype(float, copy=False), d.kitti_ry
    )


class Tracker:
    """AB3DMOT for one category. See the module docstring for frames and modes.

    `reference_body_from_ego` / `reference_ego_from_body`: AB3DMOT's camera -> IMU and IMU ->
    camera maps (composed with the ego <-> camera axis change), in which the reference mode moves
    tracks with the ego motion. The original computes the two separately from the calibration (and
    they are not exactly each other's inverse); without the second, the inverse of the first."""

    def __init__(
        self,
        config: TrackerConfig,
        ids: IdCounter | None = None,
        extra_dim: int = 0,
        reference_body_from_ego: np.ndarray | None = None,
        reference_ego_from_body: np.ndarray | None = None,
    ):
        self.config = config
        self.ids = ids if ids is not None else IdCounter()
        if config.metric not in steps.METRICS + _GIVEN_METRICS:
            raise ValueError(f"unknown affinity metric '{config.metric}'")
        if config.algorithm not in ("hungar", "greedy"):
            raise ValueError(f"unknown association algorithm '{config.algorithm}'")
        # steps.frame's metric: an overlap or a distance it computes, or an affinity computed here
        compiled = config.metric not in _GIVEN_METRICS
        self._metric = steps.METRICS.index(config.metric) if compiled else steps.GIVEN_AFFINITY
        self.extra_dim = extra_dim
        body = np.eye(4) if reference_body_from_ego is None else np.asarray(reference_body_from_ego, float)
        back = np.linalg.inv(body) if reference_ego_from_body is None else np.asarray(reference_ego_from_body, float)
        self._set_reference_frames(body, back)
        self.frame_count = 0
        self.tracks = np.zeros(0, TRACK_DTYPE)
        self.P = np.zeros((0, STATE_DIM, STATE_DIM))
        self.extras = np.zeros((0, extra_dim))
        self._last_pose: np.ndarray | None = None
        Q = np.eye(STATE_DIM) * config.process_noise
        Q[7:, 7:] *= config.process_velocity_noise_factor
        self._Q = _diagonal(config.process_noise_diag, Q)
        P0 = np.eye(STATE_DIM) * config.initial_covariance
        P0[7:, 7:] *= config.initial_velocity_covariance_factor
        self._P0 = _diagonal(config.initial_covariance_diag, P0)
        self._R = _diagonal(config.measurement_noise_diag, np.eye(MEAS_DIM) * config.measurement_noise)
        rules = (  # steps.advance's constants
            config.orientation == "turn_detection",
            int(config.min_hits),
            config.score_mode == "confidence",
            config.min_hits <= 1,
            np.nan if config.birth_score is None else float(config.birth_score),
            float(config.confidence_decay) if config.score_mode == "confidence" else 0.0,
            int(config.max_age),
            bool(config.output_coasted),
        )
        self.constants = (  # steps.frame's (of one type for every category: steps.stream_frame)
            self._Q,
            self._metric,
            float(config.threshold),
            config.algorithm == "greedy",
            config.mode != "reference",
            config.mode == "reference",
            bool(config.kitti_heading),
            np.nan if config.low_score_threshold is None else float(config.low_score_threshold),
            self._R,
            self._P0,
            rules,
            float(config.coast_score_penalty),
            config.score_mode == "confidence",
        )
        e = self.tracks
        self._no_tracks = TrackSet(
            e["id"],
            np.zeros((0, 7)),
            np.zeros((0, 3)),
            e["score"],
            np.zeros((0, extra_dim)),
            e["hits"],
            e["time_since_update"],
            e["age"],
            np.zeros(0) if config.kitti_heading else None,
        )

    # -- state -----------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything `update` depends on besides the config and the ids, as plain values and
        arrays (the tracker node's snapshots, nodes/tracker/snapshot.py)."""
        return {
            "frame_count": self.frame_count,
            "tracks": self.tracks,
            "P": self.P,
            "extras": self.extras,
            "last_pose": self._last_pose,
            "body_from_ego": self.body_from_ego,
            "ego_from_body": self.ego_from_body,
        }

    def restore(self, state: dict) -> None:
        """Continue from a `state()`: the next `update` gives what it would have given then."""
        self.frame_count = int(state["frame_count"])
        self.tracks = np.asarray(state["tracks"], dtype=self.tracks.dtype).copy()
        self.P = np.asarray(state["P"], dtype=float).reshape(len(self.tracks), STATE_DIM, STATE_DIM).copy()
        self.extras = np.asarray(state["extras"], dtype=float).reshape(len(self.tracks), self.extra_dim).copy()
        self._last_pose = None if state["last_pose"] is None else np.asarray(state["last_pose"], float).copy()
        body = np.asarray(state["body_from_ego"], float).copy()
        back = np.linalg.inv(body) if state.get("ego_from_body") is None else np.asarray(state["ego_from_body"], float)
        self._set_reference_frames(body, back.copy())

    def _set_reference_frames(self, body: np.ndarray, back: np.ndarray) -> None:
        """The reference mode's ego compensation frames, in KITTI camera axes as AB3DMOT computes
        them: camera -> IMU, IMU -> camera, its inverse."""
        self.body_from_ego, self.ego_from_body = body, back
        self._ref_cam_to_body = body @ _EGO_FROM_CAM
        self._ref_body_to_cam = _EGO_FROM_CAM.T @ back
        self._ref_cam_from_body_inv = np.linalg.inv(self._ref_body_to_cam)

    # -- per frame -------------------------------------------------------------------------
    def update(self, detections: FrameDetections, ego_pose: np.ndarray | None = None) -> TrackSet:
        """Advance one frame with this frame's detections; return the tracks to output. The
        frame is one compiled call (`steps.frame`); only the ego compensation and the Mahalanobis
        affinity come before it here, after the prediction."""
        dets = checked_detections(detections, self.extra_dim)
        predicted = self.start_frame(ego_pose)
        if not len(self.tracks) and not len(dets):
            return self._no_tracks
        given = _NO_AFFINITY
        if predicted and len(dets) and not self.compiled_affinity:
            given = self.affinity(dets.boxes)
        ry = dets.kitti_ry
        columns, self.tracks, self.P, self.extras, born = steps.frame(
            self.tracks, self.P, self.extras, not predicted, dets.boxes, dets.scores, dets.extras,
            _NO_ROWS_F if ry is None else np.asarray(ry, float), ry is not None, given, self.ids.next_id,
            self.early(), self.constants,
        )  # fmt: skip
        self.ids.next_id += born
        return self.track_set(columns)

    def start_frame(self, ego_pose: np.ndarray | None) -> bool:
        """A frame's steps before the compiled frame: count it; with an ego pose after another,
        predict and move the tracks into the new ego frame (also predict first for m_dis, whose
        affinity is computed here). Returns whether the tracks were predicted."""
        self.frame_count += 1
        compensate = ego_pose is not None and self._last_pose is not None
        predicted = bool(len(self.tracks)) and (compensate or not self.compiled_affinity)
        if predicted:
            self._predict()
            if compensate:
                self._compensate_ego(np.asarray(ego_pose, float))
        if ego_pose is not None:
            self._last_pose = np.asarray(ego_pose, float)
        return predicted

    def early(self) -> bool:
        """Whether this frame is among the first `min_hits`, whose tracks are output unconfirmed."""
        return self.frame_count <= self.config.min_hits

    @property
    def compiled_affinity(self) -> bool:
        """Whether the compiled frame computes the affinity (every metric but m_dis)."""
        return self._metric != steps.GIVEN_AFFINITY

    def track_set(self, columns: tuple) -> TrackSet:
        """The output of the compiled frame's columns (`steps.frame`)."""
        ids, velocities, hits, since, age, heading, boxes, scores, extras = columns
        kitti_ry = heading if self.config.kitti_heading else None
        return TrackSet(ids, boxes, velocities, scores, extras, hits, since, age, kitti_ry)

    def _predict(self) -> None:
        t = self.tracks
        steps.predict(t["x"], self.P, self._Q, t["time_since_update"], t["age"])

    def _compensate_ego(self, pose: np.ndarray) -> None:
        if self.config.mode == "reference":
            self._compensate_ego_reference(pose)
            return
        delta = np.linalg.solve(pose, self._last_pose)  # ego_{k-1} -> ego_k
        kalman.move_states(self.tracks["x"], self.P, delta)

    def _compensate_ego_reference(self, pose: np.ndarray) -> None:
        """AB3DMOT's compensation, in its own arithmetic (KITTI camera axes): IMU poses
        Q = C^-1 P C of the camera poses P; each track centre c goes to the IMU frame with the
        original's camera -> IMU map, becomes R_{k-1} R_k^-1 p + (Q_k^-1 t_{k-1}), and returns with
        C. Only the centres move."""
        C, C_inv, to_body = self._ref_body_to_cam, self._ref_cam_from_body_inv, self._ref_cam_to_body
        prev = C_inv @ (_EGO_FROM_CAM.T @ self._last_pose @ _EGO_FROM_CAM) @ C
        cur = C_inv @ (_EGO_FROM_CAM.T @ pose @ _EGO_FROM_CAM) @ C
        ego_xyz = _homogeneous(prev[None, :3, 3]).dot(np.linalg.inv(cur).T)[:, :3]
        ego_rot = prev[:3, :3].dot(np.linalg.inv(cur[:3, :3]))
        x = self.tracks["x"]
        cam = np.stack([-x[:, 1], -x[:, 2], x[:, 0]], axis=1)
        body = (_homogeneous(cam) @ to_body.T)[:, :3] @ ego_rot.T + ego_xyz
        rect = (_homogeneous(body) @ C.T)[:, :3]
        x[:, 0], x[:, 1], x[:, 2] = rect[:, 2], -rect[:, 0], -rect[:, 1]

    # -- association -----------------------------------------------------------------------
    def affinity(self, det_boxes: np.ndarray) -> np.ndarray:
        """Affinity (N detections, T tracks) of the Mahalanobis metric, `m_dis` (the negated
        distance: higher is better); the other metrics' is computed in the compiled frame
        (`steps.frame`)."""
        return -self._mahalanobis(det_boxes)

    def _mahalanobis(self, det_boxes: np.ndarray) -> np.ndarray:
        meas = kalman.measurements_from_boxes(det_boxes)
        states = self.tracks["x"][:, :MEAS_DIM].copy()
        states[:, 3] = steps.state_boxes(self.tracks["x"], self.config.kitti_heading)[
            :, 6
        ]  # yaw, whatever the heading convention
        diff = meas[:, None, :] - states[None, :, :]
        yaw = diff[..., 3]
        if self.config.mode == "reference":
            yaw = np.where(yaw > np.pi / 2, yaw - np.pi, yaw)
            yaw = np.where(yaw < -np.pi / 2, yaw + np.pi, yaw)
        else:
            yaw = kalman.wrap_half_turn(yaw)
        diff[..., 3] = yaw
        S_inv = np.linalg.inv(self.P[:, :MEAS_DIM, :MEAS_DIM] + self._R)
        return np.sqrt(np.maximum(np.einsum("ntk,tkl,ntl->nt", diff, S_inv, diff), 0.0))


# ego (x forward, y left, z up) <- KITTI camera (x right, y down, z forward): the reference mode's
# arithmetic runs in camera axes, as AB3DMOT's does
_EGO_FROM_CAM = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.hstack((points, np.ones((points.shape[0], 1))))


class IdCounter:
    """The track ids of a stream, shared by its categories: `next_id` is the next one handed out."""

    def __init__(self, first_id: int = 1):
        self.next_id = first_id


class StreamTracker:
    """One `Tracker` per category of one stream, with track ids unique across the categories
    (one shared counter, as in AB3DMOT's result files)."""

    def __init__(
        self,
        configs: list[TrackerConfig],
        extra_dim: int = 0,
        reference_body_from_ego: np.ndarray | None = None,
        first_id: int = 1,
        reference_ego_from_body: np.ndarray | None = None,
    ):
        if not configs:
            raise ValueError("a stream tracker needs at least one category")
        self.ids = IdCounter(first_id)
        self.extra_dim = extra_dim
        self.trackers = {
            c.category: Tracker(c, self.ids, extra_dim, reference_body_from_ego, reference_ego_from_body)
            for c in configs
        }
        self.categories = list(self.trackers)
        ordered = list(self.trackers.values())
        # one compiled call for the whole frame, when the compiled frame computes every category's
        # affinity (m_dis is numpy's, so each category's frame is its own call then)
        self._compiled = all(t.compiled_affinity for t in ordered)
        self._constants = tuple(t.constants for t in ordered)
        self._kitti_ry_out = all(t.config.kitti_heading for t in ordered)

    def update(self, detections: dict[str, FrameDetections], ego_pose: np.ndarray | None = None) -> dict[str, TrackSet]:
        """Advance every category one frame (categories without detections get none)."""
        return {
            category: tracker.update(detections.get(category) or FrameDetections.empty(tracker.extra_dim), ego_pose)
            for category, tracker in self.trackers.items()
        }

    def update_rows(
        self, detections: FrameDetections, category: np.ndarray, ego_pose: np.ndarray | None = None
    ) -> tuple[TrackSet, np.ndarray]:
        """Advance every category one frame with the frame's detections as one table, `category`
        each row's index in `categories` (len(categories): tracked by none). Returns the tracks of
        every category, the categories in their order, and each track's category index: what
        `update` gives, joined. One compiled call (`steps.stream_frame`) for the whole frame, as
        the node's frame path: per category, a frame's Python around its compiled step was about
        as costly as the step itself."""
        dets = checked_detections(detections, self.extra_dim)
        category, n = np.asarray(category, np.int64), len(self.categories)
        if category.shape != (len(dets),):
            raise ValueError(f"each of the {len(dets)} detections needs a category index, got {category.shape}")
        if len(category) and not (category.min() >= 0 and category.max() <= n):  # before any state changes
            raise ValueError(f"a detection's category index is out of range 0..{n}")
        if not self._compiled:
            groups = group_by_category(dets, category, n)
            sets = self.update(dict(zip(self.categories, groups)), ego_pose)
            return join_track_sets([sets[c] for c in self.categories])
        ordered = self.trackers.values()
        predict_first = tuple([not t.start_frame(ego_pose) for t in ordered])
        ry = dets.kitti_ry
        columns, out_category, kept, kept_P, kept_extras, counts, born = steps.stream_frame(
            tuple([t.tracks for t in ordered]), tuple([t.P for t in ordered]), tuple([t.extras for t in ordered]),
            predict_first, np.array(dets.boxes, float), np.array(dets.scores, float), np.array(dets.extras, float),
            category, _NO_ROWS_F if ry is None else np.array(ry, float), ry is not None, self.ids.next_id,
            tuple([t.early() for t in ordered]), self._constants,
        )  # fmt: skip
        self.ids.next_id += born
        start = 0
        for tracker, count in zip(ordered, counts.tolist()):
            end = start + count
            tracker.tracks, tracker.P, tracker.extras = kept[start:end], kept_P[start:end], kept_extras[start:end]
            start = end
        ids, velocities, hits, since, age, heading, boxes, scores, extras = columns
        kitti_ry = heading if self._kitti_ry_out else None
        return TrackSet(ids, boxes, velocities, scores, extras, hits, since, age, kitti_ry), out_category


def group_by_category(detections: FrameDetections, category: np.ndarray, n_categories: int) -> list[FrameDetections]:
    """Per category index 0..n_categories-1, the rows of `detections` of that category, in their
    order."""
    order, starts = steps.group_rows(np.asarray(category, np.int64), n_categories)
    ry = detections.kitti_ry
    boxes, scores, extras = detections.boxes[order], detections.scores[order], detections.extras[order]
    ry = None if ry is None else np.asarray(ry, float)[order]
    return [
        FrameDetections(boxes[a:b], scores[a:b], extras[a:b], None if ry is None else ry[a:b])
        for a, b in zip(starts[:-2].tolist(), starts[1:-1].tolist())
    ]


def join_track_sets(sets: list[TrackSet]) -> tuple[TrackSet, np.ndarray]:
    """The categories' tracks of one frame as one TrackSet, in the order given, and each row's
    index in that order."""
    with_ry = all(s.kitti_ry is not None for s in sets)
    joined = TrackSet(
        *(np.concatenate([getattr(s, name) for s in sets]) for name in _TRACK_COLUMNS),
        kitti_ry=np.concatenate([s.kitti_ry for s in sets]) if with_ry else None,
    )
    return joined, np.repeat(np.arange(len(sets)), [len(s) for s in sets])


_TRACK_COLUMNS = ("ids", "boxes", "velocities", "scores", "extras", "hits", "time_since_update", "age")
