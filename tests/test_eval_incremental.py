"""The incremental evaluator: metrics of the frames fed so far equal an offline evaluation of exactly those frames."""

from __future__ import annotations

import dataclasses
import math

import pytest

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.engine import IncrementalEvaluator
from nodes.evaluator.loading import load_ground_truth, load_results
from pipeline.formats.dataset import KittiLayout

SEQS = ("0000", "0003")


def _same(a, b, skip=()):
    assert set(a) == set(b)
    for key in a:
        if key in skip:
            continue
        x, y = a[key], b[key]
        if isinstance(x, float) and isinstance(y, float) and math.isfinite(x):
            assert x == pytest.approx(y, rel=1e-12, abs=1e-12), key
        else:
            assert x == y, key


@pytest.fixture(scope="module")
def sequences(kitti_root):
    layout = KittiLayout(kitti_root)
    counts = layout.frame_counts()
    results = kitti_root / "reference" / "ab3dmot_ego_off" / "data_0"
    return {
        s: (
            counts[s],
            load_ground_truth(layout.label_path(s), counts[s]),
            load_results(results / f"{s}.txt", counts[s]),
        )
        for s in SEQS
    }


def _offline_prefix(sequences, frames_seen, config):
    ev = IncrementalEvaluator(config)
    for seq, (_, gt, res) in sequences.items():
        k = frames_seen[seq]
        ev.add_sequence(seq, k, gt.select(gt.frame < k), res.select(res.frame < k))
    return ev.metrics()


@pytest.mark.parametrize("mode", ["default", "reference"])
def test_prefix_equals_offline_evaluation_of_the_prefix(sequences, mode):
    config = EvalConfig.from_mode(mode, "3d", 0.25)
    # the reference counts one extra frame per whole sequence (seqmap quirk): compare without it
    offline_config = dataclasses.replace(config, seqmap_extra_frame=False)
    online = IncrementalEvaluator(config)
    seen = {s: 0 for s in SEQS}
    longest = max(n for n, _, _ in sequences.values())
    checkpoints = {40, 100, longest}
    for f in range(longest):
        for seq, (n, gt, res) in sequences.items():  # the two streams interleave frame by frame
            if f < n:
                online.add_frame(seq, f, gt.select(gt.frame == f), res.select(res.frame == f))
                seen[seq] = f + 1
        if f + 1 in checkpoints:
            got, want = online.metrics(), _offline_prefix(sequences, seen, offline_config)
            assert set(got.metrics) == set(want.metrics) and "car" in want.metrics
            for cls in want.metrics:
                _same(got.metrics[cls], want.metrics[cls])
                assert len(got.curves[cls]) == len(want.curves[cls])
                for a, b in zip(got.curves[cls], want.curves[cls]):
                    _same(a, b)
    assert online.metrics().metrics["car"]["TP"] > 0


def test_prefix_metrics_change_as_frames_arrive(sequences):
    n, gt, res = sequences["0000"]
    ev = IncrementalEvaluator(EvalConfig(), ("car",))
    totals = []
    for f in range(n):
        ev.add_frame("0000", f, gt.select(gt.frame == f), res.select(res.frame == f))
        if f in (9, 59, n - 1):
            totals.append(ev.metrics().metrics["car"]["GT_total"])
    assert totals[0] < totals[1] < totals[2]
    assert totals[2] == int(((gt.obj_type == "car") | (gt.obj_type == "van")).sum())


def test_frames_of_a_sequence_must_increase(sequences):
    from pipeline.errors import InputError

    n, gt, res = sequences["0000"]
    ev = IncrementalEvaluator(EvalConfig(), ("car",))
    ev.add_frame("0000", 5, gt.select(gt.frame == 5), res.select(res.frame == 5))
    with pytest.raises(InputError, match="frame 4 added after frame 5"):
        ev.add_frame("0000", 4, gt.select(gt.frame == 4), res.select(res.frame == 4))


@pytest.mark.parametrize("mode", ["default", "reference"])
def test_frames_added_in_batches_give_the_same_evaluation_as_one_by_one(sequences, mode):
    config = EvalConfig.from_mode(mode, "3d", 0.25)
    one_by_one, batched = IncrementalEvaluator(config), IncrementalEvaluator(config)
    for seq, (n, gt, res) in sequences.items():
        for f in range(n):
            one_by_one.add_frame(seq, f, gt.select(gt.frame == f), res.select(res.frame == f))
        for first in range(0, n, 37):  # batches of 37 frames (the last one shorter)
            gt_rows, res_rows = ((o.frame >= first) & (o.frame < first + 37) for o in (gt, res))
            batched.add_frames(seq, first, min(37, n - first), gt.select(gt_rows), res.select(res_rows))
    want, got = one_by_one.metrics(), batched.metrics()
    assert set(got.metrics) == set(want.metrics) and want.metrics["car"]["TP"] > 0
    for cls in want.metrics:
        assert got.metrics[cls] == want.metrics[cls]
        assert got.curves[cls] == want.curves[cls]


def test_a_batch_with_rows_outside_its_frames_is_refused(sequences):
    from pipeline.errors import InputError

    n, gt, res = sequences["0000"]
    ev = IncrementalEvaluator(EvalConfig(), ("car",))
    with pytest.raises(InputError, match="frames 0..9: results rows carry other frame numbers"):
        ev.add_frames("0000", 0, 10, gt.select(gt.frame < 10), res.select(res.frame < 11))
