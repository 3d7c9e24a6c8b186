"""Model selection that cannot fool itself: cross-validation of the tracker's per-class settings
by whole sequences (what `mot3d tune` runs).

The sequences of a KITTI-layout split are dealt into folds (balanced by frames). For each fold and
class, every tunable choice of the default tracker (`TrackerConfig`: association metric and gate,
algorithm, life cycle, two-stage association, output score, orientation handling, Kalman noise) is
selected by a coordinate search that sees only the other folds' sequences: their tracks (one
category tracked on its own, as the tracker does), their evaluation (sAMOTA, corrected evaluation,
pooled over the training sequences), and for the noise their labels. The selected settings track the
left-out fold; the pooled out-of-fold tracks are what the report evaluates. Because the classes are
tracked independently, each class is selected on its own. The settings shipped as
`TrackerConfig.for_category`'s defaults are the same search run on the whole split.

Pure library: no printing, no processes (the command in mot3d/commands/tune.py runs the jobs).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.engine import IncrementalEvaluator
from nodes.evaluator.loading import load_ground_truth
from nodes.evaluator.objects import Objects
from nodes.tracker import kalman
from nodes.tracker.core import POINTRCNN_SETTINGS, FrameDetections, Tracker, TrackerConfig
from nodes.tracker.frames import EXTRA_DIM, split_by_class
from nodes.tracker.offline import SequenceInput
from pipeline.formats import kitti
from pipeline.formats.dataset import DetectionFrame, EgoPoses, KittiLayout, read_detection_frames, read_ego_poses

CLASSES = ("Car", "Pedestrian", "Cyclist")
SELECTION_EVAL = EvalConfig.for_iou("3d", 0.25)  # the selection objective: sAMOTA, corrected evaluation
MIN_GAIN = 1e-3  # a change must raise the pooled training sAMOTA by more than this (0.1 points) ...
CONSISTENCY_CHECKS = 3  # ... and win without each training sequence: the best of a group's first 3 that do
VARIANCE_FLOOR = 1e-4
MATCH_GATE_M = {"Car": 2.0, "Pedestrian": 1.0, "Cyclist": 1.5}  # detection-to-truth matching, ground distance


# ----------------------------------------------------------------------------------------------
# folds and data


@dataclass(frozen=True)
class Fold:
    index: int  # -1: the whole split (the shipped defaults' selection)
    test: tuple[str, ...]
    train: tuple[str, ...]


def make_folds(frames: dict[str, int], k: int) -> list[Fold]:
    """k folds of whole sequences, balanced by frames: sequences by decreasing length dealt out
    boustrophedon (fold 0, 1, ..., k-1, k-1, ..., 0, ...)."""
    seqs = sorted(frames, key=lambda s: (-frames[s], s))
    if not 2 <= k <= len(seqs):
        raise ValueError(f"need 2 <= folds <= {len(seqs)} sequences, got {k} folds")
    members: list[list[str]] = [[] for _ in range(k)]
    for i, seq in enumerate(seqs):
        lap, pos = divmod(i, k)
        members[pos if lap % 2 == 0 else k - 1 - pos].append(seq)
    return [Fold(i, tuple(sorted(m)), tuple(sorted(s for s in seqs if s not in m))) for i, m in enumerate(members)]


def whole_split(frames: dict[str, int]) -> Fold:
    return Fold(-1, (), tuple(sorted(frames)))


@dataclass
class SplitData:
    """Everything the search reads, loaded once (before the worker processes fork)."""

    root: Path
    frames: dict[str, int]
    detections: dict[str, list[DetectionFrame]]
    poses: dict[str, dict[str, EgoPoses | None]]  # ego source -> seq -> poses
    groundtruth: dict[str, Objects]
    labels: dict[str, kitti.TrackingTable]

    def sequence_input(self, seq: str, ego: str) -> SequenceInput:
        return SequenceInput(seq, self.frames[seq], self.detections[seq], self.poses[ego][seq])


def load_split(layout: KittiLayout, seqs: list[str], egos: list[str], detector: str = "pointrcnn") -> SplitData:
    counts = layout.frame_counts()
    frames = {s: counts.get(s) or layout.count_frames(s) for s in seqs}
    return SplitData(
        root=layout.root,
        frames=frames,
        detections={s: read_detection_frames(layout, s, detector, list(CLASSES), n) for s, n in frames.items()},
        poses={e: {s: read_ego_poses(layout, s, e, n) for s, n in frames.items()} for e in egos},
        groundtruth={s: load_ground_truth(layout.label_path(s), n) for s, n in frames.items()},
        labels={s: kitti.read_tracking_file(layout.label_path(s), results=False) for s in frames},
    )


# ----------------------------------------------------------------------------------------------
# evaluation of in-memory tracks


def tracks_objects(outputs) -> Objects:
    """A sequence's tracks messages as the evaluator's result rows (boxes as tracked, not rounded)."""
    parts = [t for t in outputs if len(t.ids)]
    if not parts:
        return Objects.of_frame(0, [], [], np.zeros((0, 4)), np.zeros((0, 7)), score=[])
    n = sum(len(t.ids) for t in parts)
    return Objects(
        frame=np.concatenate([np.full(len(t.ids), t.header.frame, np.int64) for t in parts]),
        track_id=np.concatenate([t.ids for t in parts]).astype(np.int64),
        obj_type=np.array([c.lower() for t in parts for c in t.classes], dtype=object),
        bbox2d=np.concatenate([t.bbox2d for t in parts]),
        boxes=np.concatenate([t.boxes for t in parts]),
        truncated=np.zeros(n, np.int64),
        occluded=np.zeros(n, np.int64),
        score=np.concatenate([t.scores for t in parts]),
    )


def track_class(frames: list[FrameDetections], config: TrackerConfig, poses: EgoPoses | None) -> Objects:
    """One class of a sequence tracked (the core alone, as `track_sequence` runs it for one
    category) straight into the evaluator's result rows: the search's inner loop."""
    tracker = Tracker(config, extra_dim=EXTRA_DIM)
    kept = []
    for f, dets in enumerate(frames):
        out = tracker.update(dets, None if poses is None else poses.matrices[f])
        if len(out):
            kept.append((f, out))
    n = sum(len(o) for _, o in kept)
    if not n:
        return Objects.of_frame(0, [], [], np.zeros((0, 4)), np.zeros((0, 7)), score=[])
    return Objects(
        frame=np.concatenate([np.full(len(o), f, np.int64) for f, o in kept]),
        track_id=np.concatenate([o.ids for _, o in kept]),
        obj_type=np.full(n, config.category.lower(), dtype=object),
        bbox2d=np.concatenate([o.extras[:, 1:5] for _, o in kept]),
        boxes=np.concatenate([o.boxes for _, o in kept]),
        truncated=np.zeros(n, np.int64),
        occluded=np.zeros(n, np.int64),
        score=np.concatenate([o.scores for _, o in kept]),
    )


# ----------------------------------------------------------------------------------------------
# Kalman noise from labels


def _label_states(data: SplitData, seq: str, category: str, ego: str):
    """(track id, frame, measurement row x y z_bottom yaw l w h) of a class's labelled objects,
    positions in the world frame of the stream's first frame when the tracker gets ego poses
    (it then tracks the objects' own motion), else in each frame's ego frame."""
    t = data.labels[seq]
    t = t.select((t.obj_type == category) & (t.track_id >= 0))
    meas = kalman.measurements_from_boxes(kitti.kitti_to_ego_boxes(t.hwl, t.xyz, t.ry))
    poses = data.poses[ego][seq]
    if poses is not None and len(t):
        T = poses.matrices[t.frame.astype(np.int64)]
        meas[:, :3] = np.einsum("nij,nj->ni", T[:, :3, :3], meas[:, :3]) + T[:, :3, 3]
        meas[:, 3] += np.arctan2(T[:, 1, 0], T[:, 0, 0])
    return t.track_id.astype(np.int64), t.frame.astype(np.int64), meas


@dataclass
class NoiseSamples:
    """Per sequence: ground-truth accelerations (3) and velocities (3), heading and size changes
    per frame (4), and detection-minus-truth residuals of matched detections (7)."""

    accelerations: np.ndarray
    velocities: np.ndarray
    shape_changes: np.ndarray
    residuals: np.ndarray


def noise_samples(data: SplitData, seq: str, category: str, ego: str) -> NoiseSamples:
    ids, frames, meas = _label_states(data, seq, category, ego)
    order = np.lexsort((frames, ids))
    ids, frames, meas = ids[order], frames[order], meas[order]
    step = (ids[1:] == ids[:-1]) & (frames[1:] == frames[:-1] + 1)  # row i -> i+1 is one frame of one object
    velocity = meas[1:, :3] - meas[:-1, :3]
    two_steps = step[1:] & step[:-1]
    acceleration = velocity[1:] - velocity[:-1]
    shape = meas[1:, 3:7] - meas[:-1, 3:7]
    shape[:, 0] = kalman.wrap_half_turn(shape[:, 0])
    return NoiseSamples(acceleration[two_steps], velocity[step], shape[step], _detection_residuals(data, seq, category))


def _detection_residuals(data: SplitData, seq: str, category: str) -> np.ndarray:
    """Measurement residuals (detection - truth) of detections matched one to one to the labelled
    boxes of their frame (Hungarian on ground distance, gated), in the ego frame."""
    t = data.labels[seq]
    t = t.select((t.obj_type == category) & (t.track_id >= 0))
    gt_meas = kalman.measurements_from_boxes(kitti.kitti_to_ego_boxes(t.hwl, t.xyz, t.ry))
    gt_rows = kitti.frame_rows(t.frame.astype(np.int64), data.frames[seq])
    out = []
    for f, frame in enumerate(data.detections[seq]):
        rows = np.flatnonzero(np.asarray(frame.classes, dtype=object) == category)
        if not len(rows) or not len(gt_rows[f]):
            continue
        det = kalman.measurements_from_boxes(frame.boxes[rows])
        gt = gt_meas[gt_rows[f]]
        dist = np.linalg.norm(det[:, None, :2] - gt[None, :, :2], axis=2)
        r, c = linear_sum_assignment(np.where(dist <= MATCH_GATE_M[category], dist, 1e6))
        ok = dist[r, c] <= MATCH_GATE_M[category]
        res = det[r[ok]] - gt[c[ok]]
        res[:, 3] = kalman.wrap_half_turn(res[:, 3])
        out.append(res)
    return np.concatenate(out) if out else np.zeros((0, 7))


def estimate_noise(samples: list[NoiseSamples]) -> dict:
    """Kalman noise diagonals from the samples of the training sequences (second moments): process
    noise of the constant-velocity model from the labelled objects' accelerations (positions and
    velocities alike: x_{k+1} - (x_k + v_k) and v_{k+1} - v_k are both the acceleration when v_k is
    the last step) and their heading and size changes; measurement noise from the detections'
    residuals; the initial covariance the measurement noise, and for the unknown velocity of a new
    track the labelled objects' mean squared velocity."""

    def moment(rows: np.ndarray, width: int) -> np.ndarray:
        if not len(rows):
            return np.full(width, 1.0)
        return np.maximum(np.mean(np.square(rows), axis=0), VARIANCE_FLOOR)

    accel = moment(np.concatenate([s.accelerations for s in samples]), 3)
    shape = moment(np.concatenate([s.shape_changes for s in samples]), 4)
    residual = moment(np.concatenate([s.residuals for s in samples]), 7)
    velocity = moment(np.concatenate([s.velocities for s in samples]), 3)
    return dict(
        process_noise_diag=_rounded([*accel, *shape, *accel]),
        measurement_noise_diag=_rounded(residual),
        initial_covariance_diag=_rounded([*residual, *velocity]),
    )


def _rounded(values) -> tuple[float, ...]:
    """Three significant digits (readable constants; the estimate is not better than that)."""
    return tuple(float(f"{v:.3g}") for v in values)


# ----------------------------------------------------------------------------------------------
# the search space


@dataclass(frozen=True)
class Grid:
    """Candidate values of each coordinate of the search (each group tried in turn, `rounds` times).
    Score-valued settings are quantiles of the training sequences' detection scores of the class."""

    name: str
    rounds: int
    association: tuple[tuple[str, float], ...]
    algorithm: tuple[str, ...]
    min_hits: tuple[int, ...]
    birth_quantiles: tuple[float, ...]
    max_age: tuple[int, ...]
    low_score_quantiles: tuple[float, ...]
    coast_penalties: tuple[float, ...]
    confidence_decays: tuple[float, ...]


GRIDS = {
    "full": Grid(
        "full",
        rounds=2,
        association=(
            ("giou_3d", -0.6),
            ("giou_3d", -0.4),
            ("giou_3d", -0.2),
            ("giou_3d", 0.0),
            ("giou_bev", -0.4),
            ("giou_bev", -0.2),
            ("dist_3d", 1.0),
            ("dist_3d", 2.0),
            ("dist_3d", 3.0),
            ("m_dis", 3.0),
            ("m_dis", 5.0),
        ),
        algorithm=("hungar", "greedy"),
        min_hits=(1, 2, 3),
        birth_quantiles=(0.9, 0.97),
        max_age=(2, 3, 4, 6),
        low_score_quantiles=(0.1, 0.25, 0.5),
        coast_penalties=(0.0, 1.0, 2.0, 4.0),
        confidence_decays=(0.5, 2.0, 8.0),
    ),
    "tiny": Grid(
        "tiny",
        rounds=1,
        association=(("giou_3d", -0.4), ("dist_3d", 2.0)),
        algorithm=("hungar",),
        min_hits=(1, 3),
        birth_quantiles=(0.9,),
        max_age=(2, 4),
        low_score_quantiles=(0.25,),
        coast_penalties=(0.0, 2.0),
        confidence_decays=(2.0,),
    ),
}


def ab3dmot_default(category: str, **overrides) -> TrackerConfig:
    """AB3DMOT's settings of a class in the default mode, every improvement off: the search's start."""
    return replace(POINTRCNN_SETTINGS[category], mode="default", **overrides)


@dataclass
class SearchContext:
    """What a fold's training sequences give the search besides their tracks."""

    scores: np.ndarray  # the class's detection scores
    noise: dict  # estimate_noise of their labels


def candidate_groups(grid: Grid, ctx: SearchContext) -> list[tuple[str, list[dict]]]:
    """(group name, candidate overrides) in search order. The noise comes last: it is the one
    choice that depends on the fold (estimated from its labels), so the searches of different folds
    share the tracks of their first steps."""

    def q(levels):
        return [round(float(np.quantile(ctx.scores, p)), 2) for p in levels] if len(ctx.scores) else []

    off_noise = dict(process_noise_diag=None, measurement_noise_diag=None, initial_covariance_diag=None)
    return [
        (
            "score",
            [dict(score_mode="detection", confidence_decay=0.0, coast_score_penalty=p) for p in grid.coast_penalties]
            + [
                dict(score_mode="confidence", confidence_decay=d, coast_score_penalty=0.0)
                for d in grid.confidence_decays
            ],
        ),
        (
            "two_stage",
            [dict(low_score_threshold=None)] + [dict(low_score_threshold=v) for v in q(grid.low_score_quantiles)],
        ),
        ("association", [dict(metric=m, threshold=t) for m, t in grid.association]),
        ("algorithm", [dict(algorithm=a) for a in grid.algorithm]),
        ("min_hits", [dict(min_hits=h) for h in grid.min_hits]),
        ("birth_score", [dict(birth_score=None)] + [dict(birth_score=v) for v in q(grid.birth_quantiles)]),
        ("max_age", [dict(max_age=a) for a in grid.max_age]),
        ("output_coasted", [dict(output_coasted=True), dict(output_coasted=False)]),
        ("orientation", [dict(orientation="turn_track"), dict(orientation="turn_detection")]),
        ("noise", [off_noise, ctx.noise]),
    ]


# switching one improvement off: (name, function(selected config, AB3DMOT's config) -> config)
IMPROVEMENTS: list[tuple[str, Callable[[TrackerConfig, TrackerConfig], TrackerConfig]]] = [
    ("two-stage association", lambda c, base: replace(c, low_score_threshold=None)),
    (
        "score refinement",
        lambda c, base: replace(c, score_mode="detection", confidence_decay=0.0, coast_score_penalty=0.0),
    ),
    (
        "life cycle",
        lambda c, base: replace(c, min_hits=base.min_hits, max_age=base.max_age, birth_score=None, output_coasted=True),
    ),
    (
        "noise from labels",
        lambda c, base: replace(c, process_noise_diag=None, measurement_noise_diag=None, initial_covariance_diag=None),
    ),
    (
        "association metric and gate",
        lambda c, base: replace(c, metric=base.metric, threshold=base.threshold, algorithm=base.algorithm),
    ),
    ("orientation handling", lambda c, base: replace(c, orientation="turn_track")),
]


def without(config: TrackerConfig, improvement: str) -> TrackerConfig:
    base = POINTRCNN_SETTINGS[config.category]
    return dict(IMPROVEMENTS)[improvement](config, base)


# ----------------------------------------------------------------------------------------------
# the search


@dataclass
class Selection:
    category: str
    ego: str
    fold: int
    train: tuple[str, ...]  # the only sequences whose tracks, labels and scores the search saw
    config: TrackerConfig
    objective: float  # pooled training sAMOTA of the selected config
    baseline: float  # ... of AB3DMOT's settings in the default mode
    evaluated: int
    trace: list = field(default_factory=list)  # (group, overrides, sAMOTA) of each change kept


class Search:
    """Coordinate search of one class with one ego source. Each group's candidates are tried with
    the other settings fixed; the best of those that raise the pooled training sAMOTA by more than
    MIN_GAIN and also win without any one training sequence (leave-one-sequence-out over the training
    sequences: a gain that hinges on a single sequence is not kept) replaces the current settings.
    Each (config, sequence)'s tracks are evaluated once (`prepare_sequence`) for every pool, across
    folds too."""

    def __init__(self, data: SplitData, category: str, ego: str, grid: Grid, on_evaluated=None):
        self.data, self.category, self.ego, self.grid = data, category, ego, grid
        self.on_evaluated = on_evaluated or (lambda: None)
        self._prepared: dict = {}
        self._frames: dict = {}
        self._samples: dict = {}
        self._scores: dict = {}

    def tracks(self, config: TrackerConfig, seq: str) -> Objects:
        if seq not in self._frames:
            self._frames[seq] = [split_by_class(f, [self.category])[self.category] for f in self.data.detections[seq]]
        return track_class(self._frames[seq], config, self.data.poses[self.ego][seq])

    def prepared(self, config: TrackerConfig, seq: str):
        """A sequence's tracks with these settings, prepared for evaluation in any pool."""
        key = (config, seq)
        if key not in self._prepared:
            ev = IncrementalEvaluator(SELECTION_EVAL, [self.category.lower()])
            gt = self.data.groundtruth[seq]
            self._prepared[key] = ev.prepare_sequence(seq, self.data.frames[seq], gt, self.tracks(config, seq))
        return self._prepared[key]

    def score(self, config: TrackerConfig, seqs) -> float:
        """Pooled sAMOTA (corrected evaluation) of the class over `seqs`."""
        key = (config, tuple(sorted(seqs)))
        if key not in self._scores:
            ev = IncrementalEvaluator(SELECTION_EVAL, [self.category.lower()])
            for s in key[1]:
                ev.add_prepared(self.prepared(config, s))
            value = ev.metrics().metrics[self.category.lower()]["sAMOTA"]
            self._scores[key] = -math.inf if value is None else float(value)
        return self._scores[key]

    def consistent(self, candidate: TrackerConfig, current: TrackerConfig, seqs) -> bool:
        """Whether the candidate also beats the current settings without each training sequence."""
        if len(seqs) < 3:
            return True
        subsets = [[s for s in seqs if s != left_out] for left_out in seqs]
        return all(self.score(candidate, sub) > self.score(current, sub) for sub in subsets)

    def context(self, seqs) -> SearchContext:
        for s in seqs:
            if s not in self._samples:
                self._samples[s] = noise_samples(self.data, s, self.category, self.ego)
        scores = [
            frame.scores[np.asarray(frame.classes, dtype=object) == self.category]
            for s in seqs
            for frame in self.data.detections[s]
        ]
        return SearchContext(np.concatenate(scores), estimate_noise([self._samples[s] for s in seqs]))

    def select(self, fold: Fold) -> Selection:
        groups = candidate_groups(self.grid, self.context(fold.train))
        current = ab3dmot_default(self.category)
        best = baseline = self.score(current, fold.train)
        evaluated, trace = 1, []
        for _ in range(self.grid.rounds):
            changed = False
            for name, candidates in groups:
                tried = []
                for overrides in candidates:
                    candidate = replace(current, **overrides)
                    if candidate != current:
                        tried.append((self.score(candidate, fold.train), len(tried), candidate, overrides))
                        evaluated += 1
                        self.on_evaluated()
                gaining = sorted((t for t in tried if t[0] > best + MIN_GAIN), key=lambda t: (-t[0], t[1]))
                for value, _, candidate, overrides in gaining[:CONSISTENCY_CHECKS]:
                    if self.consistent(candidate, current, fold.train):
                        best, current, changed = value, candidate, True
                        trace.append((name, overrides, value))
                        break
            if not changed:
                break
        return Selection(self.category, self.ego, fold.index, fold.train, current, best, baseline, evaluated, trace)


def changed_settings(config: TrackerConfig) -> dict:
    """The settings of a default-mode config that differ from AB3DMOT's for its class."""
    base = asdict(ab3dmot_default(config.category))
    return {k: v for k, v in asdict(config).items() if v != base[k]}


def config_dict(config: TrackerConfig) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}
