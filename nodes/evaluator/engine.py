"""The KITTI / AB3DMOT 3D MOT evaluation engine, usable offline and online (frame by frame).

API (what the online evaluator node calls)::

    from nodes.evaluator.config import EvalConfig
    from nodes.evaluator.engine import IncrementalEvaluator
    from nodes.evaluator.objects import Objects

    ev = IncrementalEvaluator(EvalConfig.for_iou("3d", 0.25), categories=("car", "pedestrian", "cyclist"))
    ev.add_frame("0001", frame, gt=Objects.of_frame(frame, ids, types, bbox2d, ego_boxes,
                                                    truncated=..., occluded=...),
                 results=Objects.of_frame(frame, ids, types, bbox2d, ego_boxes, score=scores))
    ev.metrics()                 # -> Evaluation of every frame added so far
    ev.metrics().metrics["car"]  # {"sAMOTA": ..., "MOTA": ..., "TP": ..., ...} (keys of the reference JSON)

* `add_frame(seq, frame, gt, results)` adds one frame of one sequence (stream); frames of a
  sequence must come in increasing order; sequences may interleave. `add_frames(seq, first,
  count, gt, results)` adds consecutive frames at once, with the same result. `gt` holds all ground-truth
  rows of the frame (DontCare regions included), `results` all tracker rows (every category).
  `add_sequence(seq, n_frames, gt, results)` adds frames 0..n_frames-1 at once (offline).
* `prepare_sequence(seq, n_frames, gt, results)` does `add_sequence`'s per-frame work (overlaps,
  pairs, ignore tests) without adding; `add_prepared(p)` adds it to any evaluator of the same
  config and categories, so the same tracks can be evaluated in several pools of sequences (model
  selection by cross-validation) at the cost of the passes only.
* `metrics()` returns the evaluation of exactly the frames added so far, identical to an offline
  evaluation of those frames (track mean scores are means over those frames). It costs one set of
  passes over the accumulated arrays: the per-frame IoU matrices, pair graphs and DontCare tests
  are computed once in add_frame, and assignments are cached across passes and calls.
* `verdicts(category)` returns, row by row, what the pass behind the reported CLEAR MOT numbers
  decided: each ground-truth box matched, missed or ignored, with its ID switches and
  fragmentations, each result box a match, a false positive or ignored (what `mot3d viz` draws;
  its counts are the metrics' FN, FP, IDS and FRAG).
* Bad input (duplicate track id in a frame, frames out of order) raises pipeline.errors.InputError.

Per class, an evaluation is a sequence of passes of the same counting with different kept result
tracks: pass 1 keeps all and collects the (mean) scores of the true positives; they give up to 40
score thresholds (recall targets 1/40 ... 1); one pass per threshold gives sMOTA / MOTA / MOTP at
that recall; a final pass at the best-MOTA threshold gives the reported CLEAR MOT numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from itertools import repeat

import numpy as np
from numba import njit

from nodes.evaluator.config import CLASS_SPECS, DONTCARE, KITTI_TYPES, EvalConfig
from nodes.evaluator.matching import Matcher, PairGraph, concat_chunks
from nodes.evaluator.objects import Objects, dontcare_covered, iou_pairs
from nodes.evaluator.scores import TrackMeans, recall_thresholds
from nodes.evaluator.trajectories import TrajectoryCounts, TrajectoryLayout
from pipeline.errors import InputError

NO_THRESHOLD = -10000.0  # the script's "keep every track" threshold


@dataclass
class Evaluation:
    """Per class (lower-case key): `metrics` with the keys of the reference JSON (fractions 0..1,
    counts as int; None where undefined in default mode) and `curves`, one record per recall threshold."""

    metrics: dict = field(default_factory=dict)
    curves: dict = field(default_factory=dict)


@dataclass
class _ClassBatch:
    """One class's rows of a batch of whole frames; pair rows index the batch's gt / result rows."""

    seq: str
    gt_frame: np.ndarray  # global frame index
    gt_seq_frame: np.ndarray  # frame index within the sequence
    gt_id: np.ndarray
    gt_ignored: np.ndarray
    res_id: np.ndarray
    res_seq_frame: np.ndarray  # frame index within the sequence
    res_score: np.ndarray
    res_ignorable: np.ndarray  # neighbouring class, too short, or in a DontCare region
    pair_gt: np.ndarray  # allowed pairs (IoU >= threshold) and their cost 1 - IoU
    pair_res: np.ndarray
    pair_cost: np.ndarray


@dataclass
class PreparedSequence:
    """One sequence's per-class rows and allowed pairs (IncrementalEvaluator.prepare_sequence)."""

    seq: str
    n_frames: int
    config: EvalConfig
    categories: tuple
    batches: dict  # class -> _ClassBatch, frames counted from the sequence's first


class _ClassData:
    """Everything one class has accumulated: rows (global indices), the pair graph, trajectory and track ids."""

    def __init__(self):
        self.gt_frame, self.gt_traj, self.gt_ignored = [], [], []
        self.res_track, self.res_ignorable = [], []
        self.gt_seq_frame, self.res_seq_frame = [], []
        self.graph = PairGraph()
        self.trajectories: dict = {}  # (seq, gt id) -> trajectory index
        self.tracks: dict = {}  # (seq, result id) -> track index
        self.track_scores: list[list[float]] = []  # per track, its boxes' scores in frame order
        self.n_gt = 0
        self.n_res = 0
        self.assignment_cache: dict = {}
        self._arrays = None

    def add(self, b: _ClassBatch) -> None:
        traj = _index_of(self.trajectories, b.seq, b.gt_id)
        n_tracks = len(self.tracks)
        tracks = _index_of(self.tracks, b.seq, b.res_id)
        self.track_scores.extend([] for _ in range(len(self.tracks) - n_tracks))
        order = np.argsort(tracks, kind="stable")
        sorted_tracks = tracks[order]
        starts = (
            np.flatnonzero(np.r_[True, sorted_tracks[1:] != sorted_tracks[:-1]])
            if len(order)
            else np.zeros(0, np.int64)
        )
        for t, chunk in zip(sorted_tracks[starts].tolist(), np.split(b.res_score[order], starts[1:])):
            self.track_scores[t].extend(chunk.tolist())
        self.graph.add(b.pair_gt, b.pair_res, b.pair_cost, self.n_gt, self.n_res)
        self.gt_frame.append(b.gt_frame)
        self.gt_seq_frame.append(b.gt_seq_frame)
        self.res_seq_frame.append(b.res_seq_frame)
        self.gt_traj.append(traj)
        self.gt_ignored.append(b.gt_ignored)
        self.res_track.append(tracks)
        self.res_ignorable.append(b.res_ignorable)
        self.n_gt += len(traj)
        self.n_res += len(tracks)
        self._arrays = None

    def arrays(self) -> ClassArrays:
        if self._arrays is None:
            gt_ignored = concat_chunks(self.gt_ignored, bool)
            self._arrays = ClassArrays(
                gt_frame=concat_chunks(self.gt_frame, np.int64),
                gt_ignored=gt_ignored,
                res_track=concat_chunks(self.res_track, np.int64),
                res_ignorable=concat_chunks(self.res_ignorable, bool),
                layout=TrajectoryLayout(concat_chunks(self.gt_traj, np.int64), gt_ignored),
            )
        return self._arrays


@dataclass(frozen=True)
class ClassArrays:
    """A class's accumulated boxes as flat arrays: ground truth rows (frame, ignored, their
    trajectories) and result rows (track index, whether ignorable when unmatched)."""

    gt_frame: np.ndarray
    gt_ignored: np.ndarray
    res_track: np.ndarray
    res_ignorable: np.ndarray
    layout: TrajectoryLayout


class IncrementalEvaluator:
    """Evaluation fed frame by frame or sequence by sequence; see the module docstring."""

    def __init__(self, config: EvalConfig | None = None, categories=("car", "pedestrian", "cyclist")):
        self.config = config or EvalConfig()
        self.categories = [c.lower() for c in categories]
        for c in self.categories:
            if c not in CLASS_SPECS:
                raise InputError(f"unknown category '{c}' (known: {', '.join(CLASS_SPECS)})")
        self._data = {c: _ClassData() for c in self.categories}
        self._type_codes = _codes({t for c in self.categories for t in CLASS_SPECS[c].types})
        self._next_frame: dict = {}
        self.n_frames = 0

    def add_frame(self, seq: str, frame: int, gt: Objects, results: Objects) -> None:
        self.add_frames(seq, frame, 1, gt, results)

    def add_frames(self, seq: str, first: int, count: int, gt: Objects, results: Objects) -> None:
        """Frames first..first+count-1 of a sequence at once (rows sorted by frame): the same as
        adding them one by one, at a fraction of the cost per frame (the online evaluator's way
        of catching up)."""
        first = int(first)
        if first < self._next_frame.get(seq, 0):
            raise InputError(f"sequence {seq}: frame {first} added after frame {self._next_frame[seq] - 1}")
        for name, objs in (("ground truth", gt), ("results", results)):
            if len(objs) and (objs.frame.min() < first or objs.frame.max() >= first + count):
                where = f"frame {first}" if count == 1 else f"frames {first}..{first + count - 1}"
                raise InputError(f"sequence {seq} {where}: {name} rows carry other frame numbers")
        self._add(seq, range(first, first + count), gt, results)
        self._next_frame[seq] = first + count

    def add_sequence(self, seq: str, n_frames: int, gt: Objects, results: Objects) -> None:
        """Frames 0..n_frames-1 of a sequence not added before (rows sorted by frame)."""
        self.add_prepared(self.prepare_sequence(seq, n_frames, gt, results))

    def prepare_sequence(self, seq: str, n_frames: int, gt: Objects, results: Objects) -> PreparedSequence:
        """`add_sequence`'s work for one sequence, not added yet (see `add_prepared`)."""
        for name, objs in (("ground truth", gt), ("results", results)):
            if len(objs) and (objs.frame.max() >= n_frames or objs.frame.min() < 0):
                raise InputError(f"sequence {seq}: {name} has frame {int(objs.frame.max())} outside 0..{n_frames - 1}")
        batches = self._batches(seq, range(n_frames), gt, results, 0)
        return PreparedSequence(seq, n_frames, self.config, tuple(self.categories), batches)

    def add_prepared(self, prepared: PreparedSequence) -> None:
        """Add a sequence prepared by an evaluator of the same config and categories."""
        if prepared.config != self.config or prepared.categories != tuple(self.categories):
            raise ValueError("a prepared sequence can only be added to an evaluator of the same config and categories")
        if prepared.seq in self._next_frame:
            raise InputError(f"sequence {prepared.seq} was already added")
        for c, batch in prepared.batches.items():
            self._data[c].add(replace(batch, gt_frame=batch.gt_frame + self.n_frames))
        self.n_frames += prepared.n_frames
        self._next_frame[prepared.seq] = prepared.n_frames
        if self.config.seqmap_extra_frame:
            self.n_frames += 1

    def _add(self, seq: str, frames, gt: Objects, results: Objects) -> None:
        offset = self.n_frames - (frames[0] if len(frames) else 0)
        for c, batch in self._batches(seq, frames, gt, results, offset).items():
            self._data[c].add(batch)
        self.n_frames += len(frames)

    def _batches(self, seq: str, frames, gt: Objects, results: Objects, frame_offset: int) -> dict:
        """Per class, the rows and allowed pairs of whole frames (ground-truth frames + frame_offset)."""
        cfg = self.config
        batches = {}
        gt, results = _by_frame(gt), _by_frame(results)
        gt_type, res_type = _type_codes(gt.obj_type), _type_codes(results.obj_type)
        dontcare = gt.select(gt_type == KITTI_TYPES.index(DONTCARE))
        keep_gt = np.isin(gt_type, self._type_codes) & (gt.track_id != -1)
        keep_res = np.isin(res_type, self._type_codes) & (results.track_id != -1)
        gt, gt_type = gt.select(keep_gt), gt_type[keep_gt]
        results, res_type = results.select(keep_res), res_type[keep_res]
        iou_gt, iou_res, cost = _allowed_pairs(gt, results, cfg)
        covered = dontcare_covered(results, dontcare, cfg.dontcare_overlap)
        small = np.abs(results.bbox2d[:, 1] - results.bbox2d[:, 3]) <= cfg.min_height
        for c in self.categories:
            spec = CLASS_SPECS[c]
            in_gt = np.isin(gt_type, _codes(spec.types))
            in_res = np.isin(res_type, _codes(spec.types))
            _check_unique_ids(seq, results.frame[in_res], results.track_id[in_res], c)
            gt_local = np.cumsum(in_gt) - 1
            res_local = np.cumsum(in_res) - 1
            keep = in_gt[iou_gt] & in_res[iou_res]
            gt_ignored = (
                (gt.occluded[in_gt] > cfg.max_occlusion)
                | (gt.truncated[in_gt] > cfg.max_truncation)
                | np.isin(gt_type[in_gt], _codes(spec.neighbours))
            )
            res_ignorable = np.isin(res_type[in_res], _codes(spec.neighbours)) | small[in_res] | covered[in_res]
            batches[c] = _ClassBatch(
                seq=seq,
                gt_frame=gt.frame[in_gt] + frame_offset,
                gt_seq_frame=gt.frame[in_gt],
                gt_id=gt.track_id[in_gt],
                gt_ignored=gt_ignored,
                res_id=results.track_id[in_res],
                res_seq_frame=results.frame[in_res],
                res_score=results.score[in_res],
                res_ignorable=res_ignorable,
                pair_gt=gt_local[iou_gt[keep]],
                pair_res=res_local[iou_res[keep]],
                pair_cost=cost[keep],
            )
        return batches

    def metrics(self) -> Evaluation:
        out = Evaluation()
        for c in self.categories:
            data = self._data[c]
            if self.config.skip_class_without_results and not data.tracks:
                continue
            out.metrics[c], out.curves[c], _ = _evaluate_class(data, self.config, self.n_frames)
        return out

    def verdicts(self, category: str) -> Verdicts:
        """Row by row, the pass behind `metrics()`'s CLEAR MOT numbers of `category` (see Verdicts)."""
        category = category.lower()
        if category not in self._data:
            raise InputError(f"category '{category}' is not evaluated (evaluated: {', '.join(self.categories)})")
        data = self._data[category]
        summary, _, final = _evaluate_class(data, self.config, self.n_frames)
        return Verdicts.of_pass(category, summary.get("best_thr"), data, final)


@dataclass
class Verdicts:
    """What one evaluation pass decided, per box: the pass whose counts are the reported CLEAR MOT
    numbers (the best-MOTA score threshold, `threshold`; None when no threshold has a positive
    MOTA and every track was kept). Ground-truth rows are the class's boxes (neighbouring types
    included, as ignored), result rows the class's tracker boxes, each with its sequence, frame
    (within the sequence) and id. Their counts are the metrics': `missed` sums to FN,
    `false_positive` to FP, `id_switch` to IDS, `fragmentation` to FRAG."""

    category: str
    threshold: float | None
    gt_seq: np.ndarray
    gt_frame: np.ndarray
    gt_id: np.ndarray
    gt_ignored: np.ndarray  # truncated, occluded or a neighbouring type: never a miss
    gt_track: np.ndarray  # id of the result track matched to it (-1: none)
    missed: np.ndarray  # not ignored and not matched: a false negative
    id_switch: np.ndarray
    fragmentation: np.ndarray
    res_seq: np.ndarray
    res_frame: np.ndarray
    res_id: np.ndarray
    res_kept: np.ndarray  # its track's score is not below the threshold
    res_matched: np.ndarray  # matched to a ground-truth box (an ignored one included)
    res_ignored: np.ndarray  # kept, unmatched, and ignorable (neighbouring class, too small, in a DontCare region)
    false_positive: np.ndarray

    @staticmethod
    def of_pass(category: str, threshold, data: _ClassData, p: _PassCounts) -> Verdicts:
        a = data.arrays()
        trajectories, tracks = list(data.trajectories), list(data.tracks)  # index -> (seq, id), in index order
        gt_traj = concat_chunks(data.gt_traj, np.int64)
        matched = p.match >= 0
        res_matched = np.zeros(len(p.kept), dtype=bool)
        res_matched[p.match[matched]] = True
        track_of_gt = np.full(len(p.match), -1, dtype=np.int64)
        track_of_gt[matched] = a.res_track[p.match[matched]]
        switch, fragment = a.layout.events(track_of_gt)
        res_id = np.array([tracks[t][1] for t in a.res_track.tolist()], dtype=np.int64)
        gt_track = np.full(len(p.match), -1, dtype=np.int64)
        gt_track[matched] = res_id[p.match[matched]]
        return Verdicts(
            category=category,
            threshold=threshold,
            gt_seq=np.array([trajectories[t][0] for t in gt_traj.tolist()], dtype=object),
            gt_frame=concat_chunks(data.gt_seq_frame, np.int64),
            gt_id=np.array([trajectories[t][1] for t in gt_traj.tolist()], dtype=np.int64),
            gt_ignored=a.gt_ignored,
            gt_track=gt_track,
            missed=~matched & ~a.gt_ignored,
            id_switch=switch,
            fragmentation=fragment,
            res_seq=np.array([tracks[t][0] for t in a.res_track.tolist()], dtype=object),
            res_frame=concat_chunks(data.res_seq_frame, np.int64),
            res_id=res_id,
            res_kept=p.kept,
            res_matched=res_matched,
            res_ignored=p.ignored_res,
            false_positive=p.kept & ~res_matched & ~p.ignored_res,
        )

    def counts(self) -> dict[str, int]:
        return {
            "FP": int(self.false_positive.sum()),
            "FN": int(self.missed.sum()),
            "IDS": int(self.id_switch.sum()),
            "FRAG": int(self.fragmentation.sum()),
        }


def _allowed_pairs(gt: Objects, results: Objects, cfg: EvalConfig):
    """Same-frame (gt row, result row, cost) with cost = 1 - IoU <= 1 - min_overlap, as the script gates."""
    rows, cols, iou = iou_pairs(gt, results, cfg.iou)
    cost = 1.0 - iou
    allowed = cost <= 1.0 - cfg.min_overlap
    return rows[allowed], cols[allowed], cost[allowed]


def _by_frame(objs: Objects) -> Objects:
    sorted_ = np.all(objs.frame[1:] >= objs.frame[:-1])
    return objs if sorted_ else objs.select(np.argsort(objs.frame, kind="stable"))


def _codes(types) -> np.ndarray:
    return np.array(sorted(KITTI_TYPES.index(t) for t in types), dtype=np.int64)


def _type_codes(obj_type: np.ndarray) -> np.ndarray:
    """Lower-case type names -> index in KITTI_TYPES (-1 for anything else): one dict lookup a row."""
    return np.array(list(map(_TYPE_CODE.get, obj_type.tolist(), repeat(-1))), dtype=np.int64)


_TYPE_CODE = {t: i for i, t in enumerate(KITTI_TYPES)}


def _index_of(index: dict, seq, ids: np.ndarray) -> np.ndarray:
    """Dense indices of (seq, id) keys, numbering new keys in order of first appearance."""
    if len(ids) == 0:
        return np.zeros(0, np.int64)
    unique, inverse = np.unique(ids, return_inverse=True)
    inverse = inverse.reshape(-1)
    first = np.full(len(unique), len(ids))
    np.minimum.at(first, inverse, np.arange(len(ids)))
    codes = np.empty(len(unique), dtype=np.int64)
    for k in np.argsort(first, kind="stable").tolist():
        codes[k] = index.setdefault((seq, int(unique[k])), len(index))
    return codes[inverse]


def _check_unique_ids(seq, frame, track_id, category) -> None:
    order = np.lexsort((track_id, frame))
    f, t = frame[order], track_id[order]
    dup = np.flatnonzero((f[1:] == f[:-1]) & (t[1:] == t[:-1]))
    if len(dup):
        i = order[dup[0]]
        raise InputError(
            f"sequence {seq}: track id {int(track_id[i])} occurs twice in frame {int(frame[i])} ({category})"
        )


# ----------------------------------------------------------------------------------------------
# one class: the passes


@dataclass
class _PassCounts:
    """The raw counts of one evaluation pass (one score threshold)."""

    tp: int  # matched ground truth, ignored ones included
    itp: int  # matched ignored ground truth
    fp: int
    fn: int
    n_gt: int  # not-ignored ground truth
    n_igt: int
    n_tr: int  # kept result boxes
    n_itr: int  # ignored result boxes
    cost_all: float  # sum of IoU (1 - cost) over all matches
    cost_counted: float  # ... over matches of not-ignored ground truth
    modp_sum: float
    traj: TrajectoryCounts
    tp_scores: np.ndarray  # track mean score of each match (ignored included) ...
    tp_scores_counted: np.ndarray  # ... and of not-ignored ground truth only
    match: np.ndarray  # per ground-truth row, the matched result row (-1: none)
    kept: np.ndarray  # per result row
    ignored_res: np.ndarray  # per result row


class _Passes:
    def __init__(self, data: _ClassData, config: EvalConfig, n_frames: int):
        a = data.arrays()
        self.config = config
        self.n_frames = n_frames
        self.gt_frame, self.gt_ignored = a.gt_frame, a.gt_ignored
        self.res_track, self.res_ignorable = a.res_track, a.res_ignorable
        self.layout = a.layout
        self.matcher = Matcher(data.graph, len(self.gt_frame), data.assignment_cache)
        self.means = TrackMeans(data.track_scores, config.reaverage_scores)
        self.ever_matched = np.zeros(len(self.res_track), dtype=bool)
        self._first = True

    def run(self, threshold: float) -> _PassCounts:
        means = self.means.current() if self._first else self.means.next_pass()
        self._first = False
        box_mean = means[self.res_track]
        kept = ~(box_mean < threshold)
        match, cost = self.matcher.match(kept)
        t = _tally(
            match, cost, kept, box_mean, self.res_track, self.res_ignorable, self.ever_matched,
            self.config.sticky_matched, self.gt_ignored, self.gt_frame, self.n_frames,
        )  # fmt: skip
        tp, itp, fn, n_gt, n_igt, n_tr, n_itr, overlaps, counted, modp, track_of_gt, scores, ignored_res = t
        return _PassCounts(
            tp=tp,
            itp=itp,
            fp=n_tr - tp - n_itr,
            fn=fn,
            n_gt=n_gt,
            n_igt=n_igt,
            n_tr=n_tr,
            n_itr=n_itr,
            cost_all=float(overlaps.sum()),  # numpy's sums (pairwise), as before the walk
            cost_counted=float(overlaps[counted].sum()),
            modp_sum=float(modp.sum()),
            traj=self.layout.counts(track_of_gt),
            tp_scores=scores,
            tp_scores_counted=scores[counted],
            match=match,
            kept=kept,
            ignored_res=ignored_res,
        )


@njit(cache=True)
def _tally(match, cost, kept, box_mean, res_track, res_ignorable, ever_matched, sticky, gt_ignored, gt_frame, n_frames):
    """One pass's counts after its matching, in one walk over the ground truth and one over the
    results (a dozen numpy calls per pass before, each over every row so far): the counts; per
    match in ground-truth order its overlap (1 - cost), whether its ground truth counts (not
    ignored) and its track's mean score; per frame the MODP term; per ground-truth row its
    matched track (-1: none); per result row whether it is ignored. `ever_matched` (the results
    matched at any pass so far) is updated in place; with `sticky` it, not this pass's matches,
    keeps a result from being ignored."""
    n_res = kept.shape[0]
    res_matched = np.zeros(n_res, np.bool_)
    n_matched = 0
    for g in range(match.shape[0]):
        if match[g] >= 0:
            res_matched[match[g]] = True
            n_matched += 1
    n_tr = n_itr = 0
    ignored_res = np.zeros(n_res, np.bool_)
    for r in range(n_res):
        ever_matched[r] |= res_matched[r]
        valid = ever_matched[r] if sticky else res_matched[r]
        if kept[r]:
            n_tr += 1
            if not valid and res_ignorable[r]:
                ignored_res[r] = True
                n_itr += 1
    itp = fn = n_gt = n_igt = 0
    overlaps, scores = np.empty(n_matched), np.empty(n_matched)
    counted = np.zeros(n_matched, np.bool_)
    frames_tp, frames_cost = np.zeros(n_frames, np.int64), np.zeros(n_frames)
    track_of_gt = np.full(match.shape[0], -1, np.int64)
    k = 0
    for g in range(match.shape[0]):
        m, ignored = match[g], gt_ignored[g]
        n_igt += ignored
        n_gt += not ignored
        if m < 0:
            fn += not ignored
            continue
        overlaps[k], scores[k], counted[k] = 1.0 - cost[g], box_mean[m], not ignored
        track_of_gt[g] = res_track[m]
        itp += ignored
        if not ignored:
            frames_tp[gt_frame[g]] += 1
            frames_cost[gt_frame[g]] += overlaps[k]  # in row order, as np.bincount's weights
        k += 1
    modp = np.ones(n_frames)
    for f in range(n_frames):
        if frames_tp[f] > 0:
            modp[f] = frames_cost[f] / frames_tp[f]
    return n_matched, itp, fn, n_gt, n_igt, n_tr, n_itr, overlaps, counted, modp, track_of_gt, scores, ignored_res


def _ratio(num, den, undefined):
    return num / float(den) if den else undefined


def _clear(p: _PassCounts, config: EvalConfig, recall_target: float, n_frames: int) -> dict:
    """CLEAR MOT numbers of one pass (the script's formulas; the default mode's fixes are EvalConfig's fields)."""
    undefined = 0.0 if config.undefined_as_script else None
    tp = p.tp if config.ignored_tp_counted else p.tp - p.itp
    if config.undefined_as_script and (p.fp + tp == 0 or tp + p.fn == 0):
        recall = precision = 0.0  # the script zeroes both when either is undefined
    else:
        recall, precision = _ratio(tp, tp + p.fn, undefined), _ratio(tp, tp + p.fp, undefined)
    if recall is None or precision is None:
        f1 = None
    else:
        f1 = 2.0 * (precision * recall) / (precision + recall) if precision + recall else 0.0
    no_gt = -float("inf") if config.undefined_as_script else None
    errors = p.fn + p.fp + p.traj.id_switches
    if p.n_gt:
        mota = 1 - errors / float(p.n_gt)
        moda = 1 - (p.fn + p.fp) / float(p.n_gt)
        smota = min(1, max(0, 1 - (errors - (1 - recall_target) * p.n_gt) / float(recall_target * p.n_gt)))
    else:
        mota = moda = smota = no_gt
    motp = _ratio(p.cost_all if config.ignored_tp_counted else p.cost_counted, tp, undefined)
    den = p.traj.counted
    return {
        "sMOTA": smota,
        "MOTA": mota,
        "MOTP": motp,
        "MODA": moda,
        "MODP": _ratio(p.modp_sum, n_frames, undefined),
        "recall": recall,
        "precision": precision,
        "F1": f1,
        "FAR": _ratio(p.fp, n_frames, undefined),
        "MT": _ratio(p.traj.mostly_tracked, den, undefined),
        "PT": _ratio(p.traj.partly_tracked, den, undefined),
        "ML": _ratio(p.traj.mostly_lost, den, undefined),
        "TP": tp,
        "FP": p.fp,
        "FN": p.fn,
        "IDS": p.traj.id_switches,
        "FRAG": p.traj.fragmentations,
    }


CURVE_KEYS = (
    "threshold",
    "recall_target",
    "sMOTA",
    "MOTA",
    "MOTP",
    "MODA",
    "MT",
    "PT",
    "ML",
    "IDS",
    "FRAG",
    "F1",
    "precision",
    "recall",
    "FAR",
    "TP",
    "FP",
    "FN",
)


def _evaluate_class(data: _ClassData, config: EvalConfig, n_frames: int) -> tuple[dict, list[dict], _PassCounts]:
    """The class's summary metrics, its curve (one record per recall threshold), and the final pass."""
    passes = _Passes(data, config, n_frames)
    first = passes.run(NO_THRESHOLD)
    if config.ignored_tp_counted:
        scores, num_gt = first.tp_scores, first.tp + first.fn
    else:
        scores, num_gt = first.tp_scores_counted, first.n_gt
    thresholds, targets = recall_thresholds(scores, num_gt, config.recall_points, config.accumulated_recall_targets)
    curve, best = [], None
    best_mota = 0
    for threshold, target in zip(thresholds, targets):
        counts = passes.run(threshold)
        m = _clear(counts, config, target, n_frames)
        curve.append({"threshold": threshold, "recall_target": target, **{k: m[k] for k in CURVE_KEYS[2:]}})
        if m["MOTA"] is not None and m["MOTA"] > best_mota:
            best, best_mota = (threshold, target, m["sMOTA"], counts), m["MOTA"]
    if config.sticky_matched:
        final = passes.run(best[0] if best else NO_THRESHOLD)
    else:  # without sticky flags a pass depends only on its threshold
        final = best[3] if best else first
    m = _clear(final, config, 1.0, n_frames)
    points = float(config.recall_points)
    summary = {
        k: m[k]
        for k in (
            "MOTA",
            "MOTP",
            "MODA",
            "recall",
            "precision",
            "F1",
            "MT",
            "PT",
            "ML",
            "TP",
            "FP",
            "FN",
            "IDS",
            "FRAG",
        )
    }
    summary.update(
        GT_total=final.n_gt + final.n_igt,
        GT_ignored=final.n_igt,
        GT_traj=len(data.trajectories),
        TR_total=final.n_tr,
        TR_ignored=final.n_itr,
        TR_traj=len(data.tracks),
    )
    if first.n_gt or config.undefined_as_script:
        summary.update(
            sAMOTA=_sum(r["sMOTA"] for r in curve) / points,
            AMOTA=_sum(r["MOTA"] for r in curve) / points,
            AMOTP=_sum(r["MOTP"] for r in curve) / points,
        )
    else:
        summary.update(sAMOTA=None, AMOTA=None, AMOTP=None)
    summary["n_thresholds"] = len(curve)
    if best is not None:
        summary.update(best_thr=float(best[0]), best_thr_recall=best[1], best_sMOTA=best[2])
    return summary, curve, final


def _sum(values) -> float:
    """Sequential sum as the script accumulates; an undefined value (None) adds nothing."""
    total = 0
    for v in values:
        if v is not None:
            total += v
    return total
